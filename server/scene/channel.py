"""Scene snapshots from a worker process to the app, with no way for either side to block.

One channel per run: a one-way pipe. The worker's ``SnapshotSender`` keeps only the newest
snapshot (latest wins) and a helper thread writes it; the app's ``SnapshotReceiver`` reads
whatever bytes are there without waiting (a non-blocking file descriptor) and keeps the
newest complete snapshot. The run manager's pump thread is the receiver's one owner: it
reads every live worker's channel and the scene feeder only ever takes the newest copy out
of memory.

Why not a ``multiprocessing.Queue`` (what this replaced): its ``get(timeout=...)`` waits
with the timeout only for the first byte; once data is there it reads the rest of the
message with no time-out. A worker that exits in the middle of a message (a queue whose
``cancel_join_thread`` drops the unsent data, or a pipe that was full when the run ended,
as at speed ``max`` with large curves) leaves half a message in a pipe whose write end the
server itself still held (the queue's own), so no end-of-file ever came: the reader, the
scene feeder, waited for good and the scene froze on the old run. Here the server closes
its copy of the write end once the worker has started, reads never wait, a partial frame at
end-of-file is dropped, and the final snapshot of a run does not depend on the pipe at all
(``write_final_snapshot``: the worker writes it to the run's folder before it exits).

Frames: a 5-byte header (big-endian uint32 payload length, one tag byte) and a pickle.
Tag ``S``: a snapshot dict (the scene contract, ``soda_lab.scene.scene``). Tag ``P``: the GNG's
prototypes ``{"weights": (n, d) float32, "ids": [n]}``; a sender writes the newest
prototypes before the snapshot they came with, so a receiver that has a snapshot has its
gallery too.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import pickle
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("soda.server")

HEADER = struct.Struct("!IB")
TAG_SNAPSHOT = ord("S")
TAG_PROTOTYPES = ord("P")
READ_CHUNK = 1 << 16
MAX_FRAME = 256 << 20  # bytes; a longer header means a corrupt stream
FINAL_SNAPSHOT = "final-snapshot.json"
"""The run folder's copy of the run's last snapshot and prototypes (``write_final_snapshot``)."""


class SnapshotSender:
    """Worker side: ``offer`` never blocks; a daemon thread writes the newest snapshot."""

    def __init__(self, conn: Any) -> None:
        self._conn = conn  # keeps the descriptor open
        self._fd = conn.fileno()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._snap: dict[str, Any] | None = None
        self._protos: dict[str, Any] | None = None
        self._sending = False
        self._closing = False
        self.broken = False
        """True once the reader went away (its end closed): offers are dropped from then."""
        self.superseded = 0
        """Snapshots replaced by a newer one before they were written (a slow reader)."""
        self._thread = threading.Thread(target=self._loop, name="soda-snapshot-send", daemon=True)
        self._thread.start()

    def offer(self, snapshot: dict[str, Any]) -> None:
        """Hand over the newest snapshot; a ``prototypes`` entry rides separately."""
        protos = snapshot.pop("prototypes", None)
        with self._lock:
            if self.broken or self._closing:
                return
            if self._snap is not None:
                self.superseded += 1
            self._snap = snapshot
            if protos is not None:
                self._protos = protos
            self._wake.set()

    def close(self, timeout: float = 5.0) -> bool:
        """Write what is pending (waiting at most ``timeout`` s), then close the pipe.

        Returns True when everything was written. After a time-out the writer thread is left
        (a daemon, blocked on a reader that does not read); the receiver drops the partial
        frame at end-of-file.
        """
        with self._lock:
            self._closing = True
            self._wake.set()
        self._thread.join(timeout)
        done = not self._thread.is_alive()
        if done:
            with contextlib.suppress(OSError):
                self._conn.close()
        return done and not self.broken

    def _loop(self) -> None:
        while True:
            # Once closing, never wait again: the wake-up that close() gave may have been
            # cleared below while the last snapshot was taken.
            if not self._closing:
                self._wake.wait()
            with self._lock:
                snap, self._snap = self._snap, None
                protos, self._protos = self._protos, None
                self._wake.clear()
                if snap is None and protos is None:
                    if self._closing:
                        return
                    continue
            try:
                if protos is not None:
                    self._write(TAG_PROTOTYPES, protos)
                if snap is not None:
                    self._write(TAG_SNAPSHOT, snap)
            except OSError:  # the reader is gone (the server closed the channel)
                with self._lock:
                    self.broken = True
                return

    def _write(self, tag: int, obj: Any) -> None:
        payload = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        view = memoryview(HEADER.pack(len(payload), tag) + payload)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]


class SnapshotReceiver:
    """App side: ``pump`` reads without blocking; ``latest`` is the newest complete copy.

    Not thread-safe for ``pump`` (one owner: the run manager's pump thread); ``latest`` and
    the counters may be read from any thread.
    """

    def __init__(self, conn: Any, run_id: str = "") -> None:
        self.run_id = run_id
        self._conn = conn
        self._fd = conn.fileno()
        os.set_blocking(self._fd, False)
        self._buf = bytearray()
        self._lock = threading.Lock()
        self._snap: bytes | None = None
        self._protos: bytes | None = None
        self.seq = 0
        """Complete snapshots received so far (the newest has this number)."""
        self.protos_seq = 0
        self.last_frame_at = time.monotonic()
        self.eof = False
        self.dropped_partial = 0
        """Bytes of an incomplete frame found at end-of-file (the worker left mid-write)."""

    def pump(self, max_bytes: int = 32 << 20) -> int:
        """Read what is there (at most ``max_bytes``) and parse whole frames; never waits.

        Returns the number of complete frames read.
        """
        if self.eof:
            return 0
        got = 0
        while got < max_bytes:
            try:
                chunk = os.read(self._fd, READ_CHUNK)
            except BlockingIOError:
                break
            except OSError:
                chunk = b""
            if not chunk:
                self._at_eof()
                break
            self._buf += chunk
            got += len(chunk)
        return self._parse()

    def latest(self) -> tuple[int, dict[str, Any] | None, int, dict[str, Any] | None]:
        """``(seq, snapshot, protos_seq, prototypes)``, the newest of each (None: none yet)."""
        with self._lock:
            seq, snap, pseq, protos = self.seq, self._snap, self.protos_seq, self._protos
        return (
            seq,
            None if snap is None else pickle.loads(snap),
            pseq,
            None if protos is None else pickle.loads(protos),
        )

    def close(self) -> None:
        if not self.eof:
            self._at_eof()

    def _at_eof(self) -> None:
        self.eof = True
        if self._buf:
            self._parse()
            self.dropped_partial = len(self._buf)
            if self._buf:
                log.warning(
                    "run %s: its snapshot channel ended inside a frame (%d bytes dropped)",
                    self.run_id,
                    len(self._buf),
                )
            self._buf.clear()
        with contextlib.suppress(OSError):
            self._conn.close()

    def _parse(self) -> int:
        frames = 0
        buf = self._buf
        pos = 0
        while len(buf) - pos >= HEADER.size:
            length, tag = HEADER.unpack_from(buf, pos)
            if length > MAX_FRAME or tag not in (TAG_SNAPSHOT, TAG_PROTOTYPES):
                log.error("run %s: corrupt snapshot stream; channel closed", self.run_id)
                del buf[:]
                self.eof = True
                with contextlib.suppress(OSError):
                    self._conn.close()
                return frames
            end = pos + HEADER.size + length
            if end > len(buf):
                break
            payload = bytes(buf[pos + HEADER.size : end])
            pos = end
            frames += 1
            with self._lock:
                if tag == TAG_SNAPSHOT:
                    self._snap = payload
                    self.seq += 1
                else:
                    self._protos = payload
                    self.protos_seq += 1
        if pos:
            del buf[:pos]
        if frames:
            self.last_frame_at = time.monotonic()
        return frames


# -- the final snapshot, in the run's folder ----------------------------------------------------


def write_final_snapshot(
    run_dir: Path, snapshot: dict[str, Any], prototypes: dict[str, Any] | None
) -> Path:
    """Write the run's last snapshot (and prototypes) to ``run_dir/final-snapshot.json``.

    Atomic (temporary file + rename). Watching an ended run shows this, so what the scene
    shows at the end never depends on a snapshot crossing the pipe in time.
    """
    doc: dict[str, Any] = {"snapshot": snapshot, "prototypes": None}
    if prototypes is not None:
        doc["prototypes"] = {
            "ids": [int(i) for i in prototypes["ids"]],
            "weights": np.asarray(prototypes["weights"], dtype=np.float32).tolist(),
        }
    path = Path(run_dir) / FINAL_SNAPSHOT
    tmp = path.with_name(f".{FINAL_SNAPSHOT}.tmp")
    tmp.write_text(json.dumps(doc, default=_jsonable))
    os.replace(tmp, path)
    return path


def read_final_snapshot(run_dir: Path) -> tuple[dict[str, Any], dict[str, Any] | None] | None:
    """``(snapshot, prototypes)`` that ``write_final_snapshot`` left, or None."""
    try:
        doc = json.loads((Path(run_dir) / FINAL_SNAPSHOT).read_text())
        snap = doc["snapshot"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    protos = doc.get("prototypes")
    if protos is not None:
        protos = {"ids": protos["ids"], "weights": np.asarray(protos["weights"], np.float32)}
    return snap, protos


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
