"""The `ombrl` command: one dataclass config per subcommand (tyro), errors printed without tracebacks."""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated
import tyro
from rich.console import Console
from rich.table import Table

from ombrl.errors import ConfigError, OmbrlError

console = Console()


def data_dir() -> Path:
    """Where generated datasets are cached: $OMBRL_DATA, else ~/.cache/ombrl/datasets."""
    return Path(os.environ.get("OMBRL_DATA", Path.home() / ".cache" / "ombrl" / "datasets")).expanduser()


def _print_summary(summary: dict, title: str) -> None:
    table = Table(title=title, show_header=False)
    for k, v in summary.items():
        table.add_row(k, f"{v:.2f}" if isinstance(v, float) else str(v))
    console.print(table)


@dataclass
class DataInfo:
    """Summarize a dataset: transitions, episodes, episode returns and D4RL normalized scores."""

    path: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="PATH")]
    """D4RL HDF5 file, or Minari dataset directory / main_data.hdf5."""
    env: str | None = None
    """Environment (hopper, walker2d, halfcheetah); default: from the file's metadata, name or dims."""
    drop_nonfinite: bool = False
    """Drop rows with NaN/inf instead of refusing the dataset."""
    json: bool = False
    """Print the summary as JSON instead of a table."""

    def run(self) -> None:
        from ombrl.data import load_dataset
        from ombrl.data.summary import summarize

        t, spec = load_dataset(self.path, self.env, self.drop_nonfinite)
        summary = {"path": str(self.path), **summarize(t, spec)}
        if self.json:
            print(json.dumps(summary, indent=2))
        else:
            _print_summary(summary, f"dataset {self.path.name}")


@dataclass
class DataMake:
    """Generate a dataset in the real environment and write it in the D4RL HDF5 layout."""

    name: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="NAME")]
    """Dataset name '<env>-<policy>', e.g. hopper-random."""
    steps: int = 1_000_000
    """Number of transitions to record."""
    out: Path | None = None
    """Output file; default: $OMBRL_DATA/<name>.hdf5 (OMBRL_DATA defaults to ~/.cache/ombrl/datasets)."""
    seed: int = 0
    """Seed of the env resets and the policy's action noise."""
    n_envs: int = 8
    """Number of environments stepped together (Gymnasium vector env)."""
    progress: bool = True
    """Show a progress bar."""

    def run(self) -> Path:
        from ombrl.data import write_d4rl
        from ombrl.data.generate import generate, random_policy
        from ombrl.envs import get_env_spec

        env_name, _, policy = self.name.partition("-")
        spec = get_env_spec(env_name)
        if policy != "random":
            raise ConfigError(f"unknown dataset {self.name!r}: only '<env>-random' can be generated so far",
                              "use e.g. hopper-random; behavior-policy datasets (medium, expert, ...) come later")
        if self.steps <= 0 or self.n_envs <= 0:
            raise ConfigError(f"--steps and --n-envs must be positive (got {self.steps}, {self.n_envs})")
        t = generate(spec, random_policy(spec.action_dim, self.seed), self.steps, self.n_envs, self.seed,
                     self.progress)
        out = self.out or data_dir() / f"{self.name}.hdf5"
        write_d4rl(out, t, attrs={"dataset": self.name, "policy": policy})
        console.print(f"wrote {len(t)} transitions ({t.n_episodes} episodes) to {out}")
        return out


@dataclass
class Demo:
    """Run the quick end-to-end pipeline on an embedded default and write a report."""

    out: Path = Path("runs/demo")
    """Folder for the demo's artifacts and report.md."""
    steps: int = 5000
    """Transitions of the random-policy Hopper dataset the demo generates."""
    seed: int = 0
    """Seed of everything the demo does."""

    def run(self) -> None:
        from ombrl.experiments.demo import run_demo

        run_demo(self.out, self.steps, self.seed)


COMMANDS: dict[str, type | dict[str, type]] = {
    "data": {"info": DataInfo, "make": DataMake},
    "demo": Demo,
}


def _usage(prog: str, table: dict) -> str:
    lines = [f"usage: {prog} COMMAND [options]   ({prog} COMMAND --help for each)", "", "commands:"]
    for name, entry in table.items():
        doc = "group: " + ", ".join(entry) if isinstance(entry, dict) else (entry.__doc__ or "").strip()
        lines.append(f"  {name:<14} {doc}")
    return "\n".join(lines)


def _dispatch(argv: list[str], table: dict, prog: str) -> None:
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage(prog, table))
        if not argv:
            raise SystemExit(2)
        return
    entry = table.get(argv[0])
    if entry is None:
        raise ConfigError(f"unknown command {argv[0]!r}", f"run `{prog} --help` for the list of commands")
    if isinstance(entry, dict):
        return _dispatch(argv[1:], entry, f"{prog} {argv[0]}")
    cfg = tyro.cli(entry, args=argv[1:], prog=f"{prog} {argv[0]}", description=entry.__doc__)
    cfg.run()


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `ombrl` command."""
    try:
        _dispatch(sys.argv[1:] if argv is None else list(argv), COMMANDS, "ombrl")
    except OmbrlError as e:
        Console(stderr=True).print(f"[bold red]error:[/] {e.message}", highlight=False)
        if e.hint:
            Console(stderr=True).print(f"  [bold]hint:[/] {e.hint}", highlight=False)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        Console(stderr=True).print("interrupted")
        raise SystemExit(130) from None


if __name__ == "__main__":
    main()
