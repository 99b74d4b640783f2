"""The canonical named datasets: each name's content checksum at its default size and seed 0, shipped with
the package (canonical.json), so `ombrl data make` can say whether this machine reproduced the data that the
committed results were made from.

The table is written by `python bench/canonical_datasets.py`, which generates all of them; it also keeps the
files that committed results were trained on before generation was machine-independent (`earlier`), with
the machine each came from where it is known.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

TABLE = Path(__file__).with_name("canonical.json")
"""The shipped table: {"rule", "machine", "datasets": {name: {steps, seed, n_envs, sha256}}, "earlier"}."""


@dataclass(frozen=True)
class Verdict:
    """How a generated file compares with the canonical table."""

    canonical: str | None
    """The canonical content checksum of this name and size, None when the table has none."""
    matches: bool
    """Whether the file's content checksum is the canonical one."""
    message: str
    """One sentence for the user."""


def load_table(path: Path = TABLE) -> dict:
    """The canonical table ({} when the package ships none)."""
    return json.loads(path.read_text()) if path.is_file() else {}


def verdict(name: str, steps: int, seed: int, n_envs: int, checksum: str,
            table: dict | None = None) -> Verdict:
    """Compare a generated file's content checksum with the canonical entry of (name, steps, seed, n_envs)."""
    table = load_table() if table is None else table
    entry = table.get("datasets", {}).get(name)
    if entry is None:
        return Verdict(None, False, f"{name}: no canonical checksum is shipped for this name")
    if (entry["steps"], entry["seed"], entry["n_envs"]) != (steps, seed, n_envs):
        return Verdict(None, False, f"{name}: the canonical checksum is of {entry['steps']} steps, seed "
                                    f"{entry['seed']}, {entry['n_envs']} envs; this file is another size or "
                                    "seed, so there is nothing to compare it with")
    if entry["sha256"] == checksum:
        return Verdict(entry["sha256"], True, f"{name}: content sha256 {checksum[:16]}... is the canonical "
                                              "file's: this machine reproduced the committed results' data")
    machine = table.get("machine", {})
    return Verdict(entry["sha256"], False,
                   f"{name}: content sha256 {checksum[:16]}... differs from the canonical "
                   f"{entry['sha256'][:16]}... (made on {machine.get('machine_cpu', '?')}, "
                   f"{machine.get('machine_isa', '?')}, {machine.get('machine_libc', '?')}). This machine "
                   "gives "
                   "other data, so runs on it are not comparable byte for byte with the committed results; "
                   "a CPU without FMA or another C library's maths change MuJoCo's last bits")
