"""Frame log on real file systems that fail: a full tmpfs, a read-only mount, a bounded one.

Needs root (mount -t tmpfs); each test mounts its own tmpfs under its tmp_path and
unmounts it afterwards. Skipped where mounting is not possible.
"""

import errno
import logging
import os
import shutil
import subprocess
import time

import can
import pytest

from hil_runtime.framelog import FrameLog, log_files, read_frames

from .test_framelog import errors, frames, seq, write_all


@pytest.fixture
def tmpfs(tmp_path):
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root and mount(8) to mount a tmpfs")
    mounted = []

    def mount(size="64k", ro=False):
        d = tmp_path / f"mnt{len(mounted)}"
        d.mkdir()
        opts = f"size={size}" + (",ro" if ro else "")
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "hil-test", str(d)], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs: {r.stderr.strip()}")
        mounted.append(d)
        return d

    yield mount
    for d in reversed(mounted):
        if subprocess.run(["umount", str(d)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(d)], capture_output=True)


def remount(d, opts):
    subprocess.run(["mount", "-o", f"remount,{opts}", str(d)], check=True, capture_output=True)


def test_full_file_system_degrades_once_keeps_the_file_readable_and_resumes_when_space_returns(tmpfs, caplog):
    caplog.set_level(logging.INFO, logger="hil_runtime.framelog")
    d = tmpfs("64k")
    filler = d / "filler"
    filler.write_bytes(os.urandom(16384))
    flog = FrameLog(d, "blf", threaded=True, flush_interval_s=60.0, retry_interval_s=0.1)
    sent = 0
    while not flog.degraded and sent < 200_000:
        write_all(flog, frames(500, start=sent))  # random payloads: little to compress
        sent += 500
        flog.flush()
    assert flog.degraded, "the 64 KiB file system never filled up"
    write_all(flog, frames(2000, start=sent))  # control goes on while the disk is full
    sent += 2000
    flog.flush()
    msgs = [r.getMessage() for r in errors(caplog)]
    assert len(msgs) == 1 and "No space left on device" in msgs[0] and "frames.blf" in msgs[0]
    written = flog.frames_written
    assert written > 0 and flog.frames_lost == sent - written
    # what is on the full disk is a valid BLF holding exactly the committed frames
    assert seq(can.LogReader(str(d / "frames.blf"))) == list(range(written))

    filler.unlink()  # the operator frees space
    time.sleep(0.15)
    flog.flush()
    assert not flog.degraded
    write_all(flog, frames(100, start=sent))
    flog.close()
    assert flog.files == [d / "frames.blf", d / "frames.0001.blf"]
    assert seq(can.LogReader(str(d / "frames.0001.blf"))) == list(range(sent, sent + 100))
    assert flog.frames_written == written + 100 and flog.was_degraded
    assert any("logging resumed" in r.getMessage() for r in caplog.records)


def test_read_only_directory_degrades_both_logs_from_the_start_and_resumes_when_writable(tmpfs, caplog):
    d = tmpfs("256k", ro=True)
    flog = FrameLog(d, "blf", threaded=True, signal_columns=("t_s",), flush_interval_s=60.0, retry_interval_s=0.1)
    assert flog.degraded
    write_all(flog, frames(300))
    for i in range(300):
        flog.signals((i,))
    flog.flush()
    msgs = [r.getMessage() for r in errors(caplog)]
    assert len(msgs) == 2 and all(os.strerror(errno.EROFS) in m for m in msgs), msgs
    assert flog.frames_lost == 300 and flog.stats()["signals"]["lost"] == 300
    assert os.listdir(d) == []

    remount(d, "rw")
    time.sleep(0.15)
    flog.flush()
    assert not flog.degraded
    write_all(flog, frames(300, start=300))
    flog.close()
    assert seq(read_frames(d)) == list(range(300, 600))
    assert (d / "signals.csv").read_text().splitlines() == ["t_s"]


def test_rotation_with_max_files_keeps_a_small_disk_from_filling(tmpfs):
    d = tmpfs("256k")
    flog = FrameLog(d, "blf", threaded=True, flush_interval_s=0.05, max_bytes=32768, max_files=4)
    n = 0
    for _ in range(40):  # ~20x what the file system holds
        write_all(flog, frames(1000, start=n))
        n += 1000
        flog.flush()
        assert not flog.degraded, flog.error
    flog.close()
    files = log_files(d)
    assert len(files) == 4 and files == flog.files
    got = [s for p in files for s in seq(can.LogReader(str(p)))]
    assert got == list(range(n - len(got), n))  # the newest frames, contiguous
    assert flog.frames_lost == 0 and flog.frames_written == n
