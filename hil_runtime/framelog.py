"""Frame and signal logs, written with python-can's own writers (BLF or ASC).

In the real-time daemon the writes happen on a background thread fed by a
queue, flushed every ``flush_interval_s``, so a stop or crash loses at most one
flush interval and a slow or failing disk never stalls control: a write error
marks the log *degraded* (reported in the status frame) and control goes on.
"""

from __future__ import annotations

import csv
import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any

import can

log = logging.getLogger(__name__)

_WRITERS = {"blf": can.BLFWriter, "asc": can.ASCWriter}


def open_writer(path: Path, fmt: str) -> Any:
    try:
        cls = _WRITERS[fmt]
    except KeyError:
        raise ValueError(f"frame_format {fmt!r}: valid: {', '.join(_WRITERS)}") from None
    return cls(str(path))


class FrameLog:
    """Frame log + optional signal CSV.

    :param directory: where to write ``frames.<fmt>`` and ``signals.csv``.
    :param fmt: ``blf`` or ``asc``.
    :param threaded: write on a background thread (real time) or inline (SIL).
    :param signal_columns: CSV header for internal signals (None: no CSV).
    """

    def __init__(self, directory: Path, fmt: str = "blf", *, flush_interval_s: float = 1.0,
                 threaded: bool = True, signal_columns: tuple[str, ...] | None = None) -> None:
        self.directory = Path(directory)
        self.fmt = fmt
        self.flush_interval_s = flush_interval_s
        self.degraded = False
        self.error: str | None = None
        self.frames_written = 0
        self.path = self.directory / f"frames.{fmt}"
        self.signals_path = self.directory / "signals.csv" if signal_columns else None
        self._writer = None
        self._csv_file = None
        self._csv = None
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._writer = open_writer(self.path, fmt)
            if signal_columns:
                self._csv_file = open(self.signals_path, "w", newline="")  # noqa: SIM115 - long-lived
                self._csv = csv.writer(self._csv_file)
                self._csv.writerow(signal_columns)
        except OSError as exc:
            self._fail(f"cannot open log in {self.directory}: {exc}")
        self._q: queue.SimpleQueue | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        if threaded:
            self._q = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._run, name="framelog", daemon=True)
            self._thread.start()
        self._last_flush = time.monotonic()

    def _fail(self, why: str) -> None:
        if not self.degraded:
            log.error("logging degraded: %s (control continues)", why)
        self.degraded = True
        self.error = why

    # --- producer side (the loop): never blocks, never raises
    def frame(self, msg: can.Message) -> None:
        if self._q is not None:
            self._q.put(("f", msg))
        else:
            self._write_frame(msg)

    def signals(self, row: tuple[Any, ...]) -> None:
        if self._csv is None:
            return
        if self._q is not None:
            self._q.put(("s", row))
        else:
            self._write_row(row)

    # --- consumer side
    def _write_frame(self, msg: can.Message) -> None:
        if self._writer is None:
            return
        try:
            self._writer.on_message_received(msg)
            self.frames_written += 1
        except (OSError, ValueError) as exc:
            self._fail(f"frame log write failed: {exc}")
            self._writer = None

    def _write_row(self, row: tuple[Any, ...]) -> None:
        try:
            self._csv.writerow(row)  # type: ignore[union-attr]
        except (OSError, ValueError) as exc:
            self._fail(f"signal log write failed: {exc}")
            self._csv = None

    def flush(self) -> None:
        try:
            if self._writer is not None:
                # BLFWriter buffers up to a 128 KiB container and has no public flush;
                # _flush() compresses and writes the buffered container now.
                inner = getattr(self._writer, "_flush", None)
                if inner is not None:
                    inner()
                fh = getattr(self._writer, "file", None)
                if fh is not None:
                    fh.flush()
            if self._csv_file is not None and self._csv is not None:
                self._csv_file.flush()
        except (OSError, ValueError) as exc:
            self._fail(f"log flush failed: {exc}")
        self._last_flush = time.monotonic()

    def _run(self) -> None:
        assert self._q is not None
        while not self._stop.is_set() or not self._q.empty():
            try:
                kind, item = self._q.get(timeout=0.05)
            except queue.Empty:
                kind = None
            if kind == "f":
                self._write_frame(item)
            elif kind == "s":
                self._write_row(item)
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self.flush()

    def close(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=10.0)
        try:
            if self._writer is not None:
                self._writer.stop()
            if self._csv_file is not None:
                self._csv_file.close()
        except (OSError, ValueError) as exc:
            self._fail(f"log close failed: {exc}")
        self._writer = None
