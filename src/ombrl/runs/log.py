"""A run's logs in one place: the records a training loop emits (evaluations, rounds, episodes), their files
in the run folder and their TensorBoard scalars.

`RunLog` keeps every record of its streams. `write()` rewrites each stream's JSON-lines file (and the
optional JSON document of all streams) atomically, so a reader never sees half a line and the files can be
made to match a checkpoint exactly; `close()` closes the event files, and leaving its `with` block closes it
on error too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from ombrl.runs.files import RunFile, write_lines, write_record
from ombrl.tblog import EventLog


@dataclass(frozen=True)
class Stream:
    """One kind of record of a run."""

    file: RunFile | None = None
    """JSON-lines file of the records in the run folder (None: none of its own)."""
    step: str | None = None
    """The records' step entry; with it, each record's numbers become TensorBoard scalars at that step."""
    prefix: str = ""
    """TensorBoard tag prefix of the scalars (`prefix/name`)."""


class RunLog:
    """The records of one run folder, their files and their event files.

    `streams` names each kind of record; `document`, when given, is a file holding one indented JSON object
    {stream: records} of every stream; `tensorboard` turns the event files on."""

    def __init__(self, folder: str | Path, streams: dict[str, Stream], tensorboard: bool = False,
                 document: RunFile | None = None) -> None:
        self.folder = Path(folder)
        self.streams = dict(streams)
        self.document = document
        self._records: dict[str, list[dict]] = {name: [] for name in streams}
        self._events = EventLog(self.folder, tensorboard)

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def restore(self, **records: Iterable[dict]) -> None:
        """Replace streams' records with the ones a checkpoint kept (their scalars were logged already)."""
        for name, rows in records.items():
            self._records[name] = [dict(r) for r in rows]

    def append(self, stream: str, record: dict) -> None:
        """Keep `record` (JSON-able) and log its numbers as scalars when the stream has a step."""
        self._records[stream].append(record)
        s = self.streams[stream]
        if s.step is not None:
            self._events.scalars(int(record[s.step]), record, s.prefix, skip=(s.step,))

    def records(self, stream: str) -> list[dict]:
        """The records of `stream` so far, in order (a copy of the list)."""
        return list(self._records[stream])

    def write(self) -> None:
        """Rewrite every stream's file, and the document, from the records kept (atomically)."""
        for name, s in self.streams.items():
            if s.file is not None:
                write_lines(self.folder, s.file, self._records[name])
        if self.document is not None:
            write_record(self.folder, self.document, self._records)

    def close(self) -> None:
        """Close the event files (the JSON files are only written by `write`)."""
        self._events.close()
