"""Export a MOPO run stopped before its budget from its last checkpoint: curve.jsonl, rounds.jsonl and the
figures (curve.png, diagnostics.png), as `ombrl mopo` writes them at the end of a run.

    python results/learning-check/export_stopped_run.py RUN OUT
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import flax.serialization

from ombrl.experiments.figures import write_agent_figures


def main() -> None:
    run, out = Path(sys.argv[1]), Path(sys.argv[2])
    raw = flax.serialization.msgpack_restore((run / "checkpoint.msgpack").read_bytes())
    log = json.loads(raw["log"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "curve.jsonl").write_text("".join(json.dumps(c) + "\n" for c in log["curve"]))
    (out / "rounds.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log["rounds"]))
    res = {"best": log["best"], "last": log["curve"][-1], "updates": log["updates"], "curve": log["curve"],
           "rounds": log["rounds"]}
    (out / "results.json").write_text(json.dumps({k: res[k] for k in ("best", "last", "updates")}, indent=2))
    cfg = json.loads((run / "config.json").read_text())["mopo"]
    write_agent_figures(out, res, f"MOPO darmdn (all data), h={cfg['horizon']}, lambda={cfg['penalty']:g}, "
                                  f"stopped at {log['updates']} updates")
    print(f"{run}: {log['updates']} updates exported to {out}")


if __name__ == "__main__":
    main()
