"""TensorBoard event files in a run folder (tensorboardX), so `tensorboard --logdir runs` shows every curve.

`EventLog(folder)` writes scalars under `folder/tensorboard/`: the model stage hands it `fit(on_epoch=)`'s
dicts, and `runlog.RunLog` (MOPO's and online SAC's logs) the records it keeps. `read_scalars` parses the
files back (the TFRecord framing and tensorboardX's Event protobuf), for tests and reports.
"""

from __future__ import annotations

import struct
from pathlib import Path

TB_DIR = "tensorboard"


class EventLog:
    """Scalars of one run, keyed by a step (epoch, SAC updates, env steps)."""

    def __init__(self, folder: str | Path, enabled: bool = True) -> None:
        self.enabled = enabled
        self._writer = None
        self.dir = Path(folder) / TB_DIR

    def _open(self):
        if self._writer is None:
            from tensorboardX import SummaryWriter

            self._writer = SummaryWriter(str(self.dir), flush_secs=10)
        return self._writer

    def scalars(self, step: int, values: dict, prefix: str = "", skip: tuple[str, ...] = ()) -> None:
        """Write every finite number of `values` as `prefix/name` at `step`."""
        if not self.enabled:
            return
        w = self._open()
        for k, v in values.items():
            if k in skip or isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                continue
            w.add_scalar(f"{prefix}/{k}" if prefix else k, float(v), int(step))

    def hook(self, step_key: str, prefix: str, skip: tuple[str, ...] = ()):
        """A callback for the stages' hooks: logs a dict at its `step_key` entry."""
        def on(values: dict) -> None:
            self.scalars(int(values[step_key]), values, prefix, skip=(step_key, *skip))
        return on

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def read_scalars(folder: str | Path) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value), ...]} of every event file under `folder` (a run folder or its tensorboard/)."""
    from tensorboardX.proto import event_pb2

    folder = Path(folder)
    files = sorted((folder / TB_DIR if (folder / TB_DIR).is_dir() else folder).rglob("events.out.tfevents*"))
    out: dict[str, list[tuple[int, float]]] = {}
    for f in files:
        data = f.read_bytes()
        i = 0
        while i + 12 <= len(data):
            (n,) = struct.unpack("<Q", data[i:i + 8])
            payload = data[i + 12:i + 12 + n]  # length, its crc, payload, its crc
            i += 12 + n + 4
            ev = event_pb2.Event()
            ev.ParseFromString(payload)
            for v in ev.summary.value:
                out.setdefault(v.tag, []).append((int(ev.step), float(v.simple_value)))
    return out
