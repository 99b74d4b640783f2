"""Run folders for the experiment stages: the helpers live in `ombrl.runfolder`, below every stage."""

from ombrl.runfolder import (
                             RUN_FILE,
                             claim_run,
                             differing_fields,
                             file_checksum,
                             identity_hash,
                             read_run_info,
                             update_run_info,
                             write_json,
                             write_run_info,
)

__all__ = ["RUN_FILE", "claim_run", "differing_fields", "file_checksum", "identity_hash", "read_run_info",
           "update_run_info", "write_json", "write_run_info"]
