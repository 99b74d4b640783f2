"""Export a MOPO run stopped before its budget from its last checkpoint: curve.jsonl, rounds.jsonl,
results.json and the figures (curve.png, diagnostics.png), as `ombrl mopo` writes them at the end of a run.

    python bench/learning_check/export_stopped_run.py RUN OUT
"""

from __future__ import annotations

import sys
from pathlib import Path

from ombrl.checkpoint import Checkpointer
from ombrl.report.figures import write_agent_figures
from ombrl.runs import CHECKPOINT, CURVE, RESULTS, ROUNDS, read_config, write_lines, write_record


def main() -> None:
    run, out = Path(sys.argv[1]), Path(sys.argv[2])
    peeked = Checkpointer.file(CHECKPOINT.path(run), meta_key="log").peek_meta()
    if peeked is None:
        raise SystemExit(f"error: {run} holds no {CHECKPOINT.name}")
    log = peeked.meta
    out.mkdir(parents=True, exist_ok=True)
    write_lines(out, CURVE, log["curve"])
    write_lines(out, ROUNDS, log["rounds"])
    res = {"best": log["best"], "last": log["curve"][-1], "updates": log["updates"], "curve": log["curve"],
           "rounds": log["rounds"]}
    write_record(out, RESULTS, {k: res[k] for k in ("best", "last", "updates")})
    cfg = read_config(run)["mopo"]
    write_agent_figures(out, res, f"MOPO darmdn (all data), h={cfg['horizon']}, lambda={cfg['penalty']:g}, "
                                  f"stopped at {log['updates']} updates")
    print(f"{run}: {log['updates']} updates exported to {out}")


if __name__ == "__main__":
    main()
