"""Frame and signal logs: rotation, periodic flush, and write failures that never reach control.

Failures are injected two ways: by replacing the one function that writes to disk
(deterministic, any user) and, in test_framelog_fs.py, with real file systems.
"""

import csv
import errno
import logging
import os
import shutil
import threading
import time

import can
import pytest

from hil_runtime import framelog
from hil_runtime.framelog import FrameLog, log_files, read_frames

T0 = 1.7e9


def frames(n, start=0, fid=0x0B0):
    """n frames whose payload is their sequence number (4 bytes, little endian) and 2 random bytes."""
    return [can.Message(arbitration_id=fid, data=(start + i).to_bytes(4, "little") + os.urandom(2),
                        timestamp=T0 + (start + i) * 1e-3, is_extended_id=False, is_rx=True)
            for i in range(n)]


def seq(msgs):
    return [int.from_bytes(bytes(m.data[:4]), "little") for m in msgs]


def errors(caplog, text="logging degraded"):
    return [r for r in caplog.records if r.levelno >= logging.ERROR and text in r.getMessage()]


def write_all(flog, msgs):
    for m in msgs:
        flog.frame(m)


# --------------------------------------------------------------------------- round trip, rotation


@pytest.mark.parametrize("threaded", [True, False])
def test_every_frame_and_row_reads_back(tmp_path, threaded):
    flog = FrameLog(tmp_path, "blf", threaded=threaded, signal_columns=("t_s", "x"))
    sent = frames(5000)
    for i, m in enumerate(sent):
        flog.frame(m)
        flog.signals((i, i * 0.5))
    flog.close()
    back = list(can.LogReader(str(tmp_path / "frames.blf")))
    assert seq(back) == list(range(5000))
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m in sent]
    assert back[-1].timestamp == pytest.approx(sent[-1].timestamp, abs=1e-5)
    rows = list(csv.reader((tmp_path / "signals.csv").open()))
    assert rows[0] == ["t_s", "x"] and len(rows) == 5001 and rows[-1] == ["4999", "2499.5"]
    assert flog.frames_written == 5000 and flog.frames_lost == 0 and not flog.was_degraded
    assert flog.files == [tmp_path / "frames.blf"]


@pytest.mark.parametrize("fmt", ["blf", "asc"])
def test_rotation_makes_files_each_readable_and_loses_no_frame_at_a_boundary(tmp_path, fmt):
    max_bytes = 16384
    flog = FrameLog(tmp_path, fmt, threaded=True, flush_interval_s=0.05, max_bytes=max_bytes)
    n = 30000
    write_all(flog, frames(n))
    flog.close()
    files = log_files(tmp_path, f"frames.{fmt}")
    assert files == flog.files
    assert len(files) >= 5, files
    assert files[0].name == f"frames.{fmt}" and files[1].name == f"frames.0001.{fmt}"
    total = []
    for p in files:
        got = seq(can.LogReader(str(p)))  # each file on its own is a complete log
        assert got, p
        total += got
        assert p.stat().st_size <= max_bytes + 1024, (p, p.stat().st_size)
    assert total == list(range(n))  # in order, nothing lost or repeated across the boundaries
    assert seq(read_frames(tmp_path, fmt)) == total
    assert flog.stats()["frames"] == {**flog.stats()["frames"], "written": n, "lost": 0, "failures": 0}


def test_max_files_keeps_the_newest_files(tmp_path):
    flog = FrameLog(tmp_path, "blf", threaded=False, max_bytes=8192, max_files=3)
    n = 20000
    write_all(flog, frames(n))
    flog.close()
    files = log_files(tmp_path)
    assert len(files) == 3 and files == flog.files
    assert not (tmp_path / "frames.blf").exists()  # the oldest went first
    total = [s for p in files for s in seq(can.LogReader(str(p)))]
    assert total == list(range(n - len(total), n))  # the newest frames, contiguous, ending at the last one
    numbers = [int(p.name.split(".")[1]) for p in files]
    assert numbers == list(range(numbers[0], numbers[0] + 3))


def test_signal_csv_rotates_with_a_header_in_every_file(tmp_path):
    flog = FrameLog(tmp_path, "blf", threaded=True, signal_columns=("t_s", "state", "z_mm"), max_bytes=4096)
    for i in range(3000):
        flog.signals((i, "ACTIVE", round(i * 0.001, 3)))
    flog.close()
    files = log_files(tmp_path, "signals.csv")
    assert len(files) >= 3 and files == flog.signal_files
    rows = []
    for p in files:
        content = list(csv.reader(p.open()))
        assert content[0] == ["t_s", "state", "z_mm"], p
        rows += content[1:]
        assert p.stat().st_size <= 4096 + 64
    assert [int(r[0]) for r in rows] == list(range(3000))


# --------------------------------------------------------------------------- flush: readable while running


def test_periodic_flush_makes_the_open_file_readable_with_the_header_updated(tmp_path):
    flog = FrameLog(tmp_path, "blf", threaded=True, flush_interval_s=0.1)
    try:
        write_all(flog, frames(2000))
        deadline = time.monotonic() + 10
        while flog.frames_written < 2000 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert flog.frames_written == 2000  # committed by the timer, no stop needed
        reader = can.BLFReader(str(tmp_path / "frames.blf"))
        assert reader.object_count == 2000  # header rewritten at the flush
        assert reader.file_size == (tmp_path / "frames.blf").stat().st_size
        assert seq(reader) == list(range(2000))
    finally:
        flog.close()


def test_explicit_flush_waits_for_the_writer_thread(tmp_path):
    flog = FrameLog(tmp_path, "blf", threaded=True, flush_interval_s=60.0)
    write_all(flog, frames(100))
    assert flog.flush() is True
    assert seq(can.LogReader(str(tmp_path / "frames.blf"))) == list(range(100))
    flog.close()


# --------------------------------------------------------------------------- injected failures


class Disk:
    """Replaces framelog._pwrite_all: when full, writes half of the data, then ENOSPC."""

    def __init__(self, monkeypatch, err=errno.ENOSPC):
        self.full = False
        self.err = err
        self.real = framelog._pwrite_all
        monkeypatch.setattr(framelog, "_pwrite_all", self)

    def __call__(self, fd, data, offset):
        if not self.full:
            return self.real(fd, data, offset)
        self.real(fd, memoryview(data)[: len(data) // 2], offset)  # a torn write, as a full disk does
        raise OSError(self.err, os.strerror(self.err))


def test_disk_full_degrades_once_keeps_files_valid_and_resumes(tmp_path, monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="hil_runtime.framelog")
    disk = Disk(monkeypatch)
    flog = FrameLog(tmp_path, "blf", threaded=True, flush_interval_s=60.0, retry_interval_s=0.1)
    write_all(flog, frames(1000))
    flog.flush()
    assert flog.frames_written == 1000 and not flog.degraded
    disk.full = True
    for k in range(5):  # many frames and flushes while full: one log line
        write_all(flog, frames(1000, start=1000 + 1000 * k))
        flog.flush()
    assert flog.degraded and flog.was_degraded
    assert "No space left on device" in flog.error and "frames.blf" in flog.error
    assert len(errors(caplog)) == 1
    assert flog.frames_written == 1000 and flog.frames_lost == 5000
    # the torn write was cut back: the file still reads back, exactly the committed frames
    assert seq(can.LogReader(str(tmp_path / "frames.blf"))) == list(range(1000))
    disk.full = False
    time.sleep(0.15)
    flog.flush()  # the retry opens the next file
    assert not flog.degraded and flog.was_degraded
    assert any("logging resumed" in r.getMessage() for r in caplog.records)
    write_all(flog, frames(500, start=6000))
    flog.flush()
    # a flapping disk: full again right after; degraded again, but no new log line (rate limit)
    disk.full = True
    write_all(flog, frames(100, start=6500))
    flog.flush()
    assert flog.degraded and len(errors(caplog)) == 1
    disk.full = False
    time.sleep(0.15)
    flog.flush()
    assert not flog.degraded
    flog.close()
    assert [p.name for p in flog.files] == ["frames.blf", "frames.0001.blf", "frames.0002.blf"]
    back = seq(read_frames(tmp_path))
    assert back == list(range(1000)) + list(range(6000, 6500))
    st = flog.stats()["frames"]
    assert st["written"] == 1500 and st["lost"] == 5100 and st["failures"] == 2
    assert st["written"] + st["lost"] == 6600  # every frame accounted for


def test_a_retry_on_a_still_full_disk_leaves_no_empty_files_and_no_more_log_lines(tmp_path, monkeypatch, caplog):
    disk = Disk(monkeypatch)
    flog = FrameLog(tmp_path, "blf", threaded=False, retry_interval_s=0.01)
    write_all(flog, frames(10))
    disk.full = True
    flog.flush()
    for _ in range(5):
        time.sleep(0.02)
        flog.flush()  # each retry fails at the header commit
    assert flog.degraded and len(errors(caplog)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames.blf"]  # no torn or empty frames.0001.blf
    disk.full = False
    time.sleep(0.02)
    flog.flush()
    flog.close()
    assert [p.name for p in flog.files] == ["frames.blf", "frames.0001.blf"]


def test_a_log_that_cannot_be_opened_degrades_and_control_calls_still_return(tmp_path, monkeypatch, caplog):
    real_open = os.open

    def denied(path, *a, **kw):
        if str(path).startswith(str(tmp_path)):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, *a, **kw)

    monkeypatch.setattr(framelog.os, "open", denied)
    flog = FrameLog(tmp_path, "blf", threaded=True, signal_columns=("a",), retry_interval_s=60.0)
    assert flog.degraded
    write_all(flog, frames(1000))
    for i in range(1000):
        flog.signals((i,))
    flog.close()
    assert flog.frames_written == 0 and flog.frames_lost == 1000
    assert flog.stats()["signals"]["lost"] == 1000
    msgs = [r.getMessage() for r in errors(caplog)]
    assert len(msgs) == 2  # one per log (frames, signals), not one per item
    assert all("Permission denied" in m for m in msgs)
    assert any("frames.blf" in m for m in msgs) and any("signals.csv" in m for m in msgs)
    assert list(tmp_path.iterdir()) == []


def test_directory_removed_while_running_is_detected_and_recreated(tmp_path, caplog):
    d = tmp_path / "logs"
    flog = FrameLog(d, "blf", threaded=True, flush_interval_s=60.0, retry_interval_s=0.1)
    write_all(flog, frames(100))
    flog.flush()
    shutil.rmtree(d)
    write_all(flog, frames(100, start=100))  # written into a file that no longer exists
    flog.flush()
    assert flog.degraded and "deleted" in flog.error
    assert len(errors(caplog)) == 1
    time.sleep(0.15)
    flog.flush()
    assert not flog.degraded
    write_all(flog, frames(100, start=200))
    flog.close()
    assert seq(read_frames(d)) == list(range(200, 300))
    assert flog.frames_lost == 100 and flog.frames_written == 200  # the 100 before rmtree were written, then removed


def test_writer_that_falls_behind_drops_and_counts_instead_of_growing(tmp_path, monkeypatch, caplog):
    gate = threading.Event()
    real_write = framelog._FrameStream.write

    def slow(self, item):
        gate.wait(10)
        real_write(self, item)

    monkeypatch.setattr(framelog._FrameStream, "write", slow)
    flog = FrameLog(tmp_path, "blf", threaded=True, max_queue=50)
    write_all(flog, frames(500))  # the loop side: returns at once whatever the writer does
    assert flog.degraded and flog.dropped >= 500 - 51
    assert len(errors(caplog)) == 1 and "fell behind" in errors(caplog)[0].getMessage()
    gate.set()
    flog.flush()
    assert not flog.degraded
    flog.close()
    assert flog.frames_written + flog.dropped == 500
    assert len(list(can.LogReader(str(tmp_path / "frames.blf")))) == flog.frames_written


def test_an_unwritable_frame_is_counted_and_the_log_goes_on(tmp_path, caplog):
    flog = FrameLog(tmp_path, "blf", threaded=True)
    flog.frame(can.Message(arbitration_id=1, data=b"\0" * 8, dlc=300, check=False))  # BLF cannot hold dlc 300
    write_all(flog, frames(10))
    flog.close()
    assert seq(can.LogReader(str(tmp_path / "frames.blf"))) == list(range(10))
    st = flog.stats()["frames"]
    assert st["unwritable"] == 1 and st["lost"] == 1 and not flog.degraded
    assert any("cannot write" in r.getMessage() for r in caplog.records)


def test_close_reports_a_failing_final_flush_and_does_not_raise(tmp_path, monkeypatch, caplog):
    disk = Disk(monkeypatch, err=errno.EIO)
    flog = FrameLog(tmp_path, "blf", threaded=True, flush_interval_s=60.0)
    write_all(flog, frames(100))
    flog.flush()
    write_all(flog, frames(100, start=100))
    disk.full = True
    flog.close()
    assert flog.was_degraded and "Input/output error" in flog.error
    assert len(errors(caplog)) == 1
    assert seq(can.LogReader(str(tmp_path / "frames.blf"))) == list(range(100))


def test_unknown_format_is_refused():
    with pytest.raises(ValueError, match="frame_format 'mf4': valid: blf, asc"):
        FrameLog("unused", "mf4")


# --------------------------------------------------------------------------- status frame


def test_degraded_logging_sets_the_status_frame_bit(tmp_path, monkeypatch):
    """The daemon copies flog.degraded into the core every tick; the status frame carries it."""
    from pathlib import Path

    from hil_runtime.config import load_config
    from hil_runtime.core import RuntimeCore
    from hil_runtime.sil import build_plugins

    cfg = load_config(Path(__file__).resolve().parents[2] / "configs" / "gearbox.yaml")
    obs, ctrl, _ = build_plugins(cfg)
    core = RuntimeCore(cfg, obs, ctrl)
    status = cfg.db.get_message_by_name(cfg.frames.status.message)
    disk = Disk(monkeypatch)
    flog = FrameLog(tmp_path, "blf", threaded=False)

    t = 0.0

    def bits(ticks=30):  # the LoggingDegraded bit of the status frames sent in these ticks
        nonlocal t
        out = []
        for _ in range(ticks):
            core.logging_degraded = flog.degraded  # what daemon.py does each tick
            out += [cfg.db.decode_message(fid, data, decode_choices=False)["LoggingDegraded"]
                    for fid, data in core.step(t, []) if fid == status.frame_id]
            t += core.dt_s
        assert out
        return set(out)

    assert bits() == {0}
    disk.full = True
    flog.frame(frames(1)[0])
    flog.flush()
    assert bits() == {1}
    flog.close()


def test_a_crash_of_the_writer_thread_shows_as_degraded(tmp_path, monkeypatch, caplog):
    def broken(self):
        raise RuntimeError("bug")

    monkeypatch.setattr(FrameLog, "_flush_now", broken)
    flog = FrameLog(tmp_path, "blf", threaded=True, flush_interval_s=0.01)
    deadline = time.monotonic() + 10
    while not flog.degraded and time.monotonic() < deadline:
        flog.frame(frames(1)[0])  # the loop side goes on regardless
        time.sleep(0.01)
    assert flog.degraded and flog.error == "log writer thread failed: RuntimeError: bug"
    assert len(errors(caplog)) == 1
    flog.close()  # does not raise


def test_a_new_log_in_the_same_directory_replaces_the_previous_one_entirely(tmp_path):
    old = FrameLog(tmp_path, "blf", threaded=False, max_bytes=8192)
    write_all(old, frames(20000))
    old.close()
    assert len(log_files(tmp_path)) > 3
    new = FrameLog(tmp_path, "blf", threaded=False, max_bytes=8192)
    write_all(new, frames(10, start=100000))
    new.close()
    assert log_files(tmp_path) == [tmp_path / "frames.blf"]  # no stale frames.0001.blf of the old run
    assert seq(read_frames(tmp_path)) == list(range(100000, 100010))
