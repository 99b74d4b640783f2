"""The run store: every file of a run folder, its one reader and its one writer.

`ombrl.runs.files` declares each file (`RunFile`: its name, what it holds, whether an archive keeps it) and
reads and writes the JSON records; `ombrl.runs.folder` gives a run its identity (run.json) and claims its
folder; `ombrl.runs.records` holds the typed records of a MOPO run; `ombrl.runs.log` writes a training
loop's record streams. No module outside this package names a run-folder file (tests/test_runs.py).
"""

from ombrl.runs.files import *  # noqa: F403 (the store's face: every declared file and its readers)
from ombrl.runs.files import __all__ as _files
from ombrl.runs.folder import (
           RESULT_NEUTRAL,
           agent_inputs,
           claim_run,
           differing_fields,
           flatten,
           identity_hash,
           read_run,
           result_params,
           run_key,
)
from ombrl.runs.records import AgentResult, EvalPoint, TrainingCompute

__all__ = [*_files, "RESULT_NEUTRAL", "agent_inputs", "claim_run", "differing_fields", "flatten",
           "identity_hash", "read_run", "result_params", "run_key", "AgentResult", "EvalPoint",
           "TrainingCompute"]
