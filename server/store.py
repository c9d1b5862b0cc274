"""The lab's persistent store: SQLite in WAL mode (``DATA/lab.sqlite``) plus run folders.

Tables:

``runs``     one row per run: ``id`` (12 hex digits), ``kind``, ``map``, ``seed``, ``config``
             (the validated params, JSON), ``speed``, ``code_version`` (``soda.__version__``
             plus the git revision when there is one), ``status``, ``pid``, ``heartbeat``
             (epoch s of the worker's last sign of life), ``progress`` (JSON), ``created``,
             ``updated`` (epoch s), ``error``, ``name`` (free text or NULL), ``tags`` (JSON list
             of strings). Databases written before ``name`` and ``tags`` existed get the
             two columns on opening (``ADDED_COLUMNS``); their runs have no name, no tags.
``metrics``  long format: ``run_id``, ``step``, ``episode``, ``key``, ``value``.

Artifacts live in ``DATA/runs/<id>/`` (GNG, checkpoints, figures, metrics.csv). User maps
live in ``DATA/maps/<name>.yaml`` + ``.pgm`` (ROS ``map_server`` form, ``MapStore``); the
built-in maps (``soda.sim.mapio.builtin_map_names``) can be neither replaced nor deleted. An
overwritten user map is kept in ``DATA/maps/.versions/<name>.<n>.yaml`` + ``.pgm``.

Recovery (``recover``): after a crash (even SIGKILL of the server) rows left ``running``,
``paused`` or ``queued`` have no worker any more (workers die with the server), so they
become ``interrupted``: resumable from their last checkpoint. Every commit is durable across
a process crash (WAL, ``synchronous=NORMAL``), so nothing finished is lost.

One connection, shared by the server's threads under a lock (plumbing: the API's request
threads, the run manager's pump). Workers never touch the database.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import secrets
import shutil
import sqlite3
import subprocess
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from soda_lab.errors import ApiError
from soda_lab.models import MAP_NAME_PATTERN

import soda
from soda.sim import map_checks
from soda.sim.grid import FREE, OCCUPIED, UNKNOWN, MapError, OccupancyGrid
from soda.sim.mapio import (
    IMAGE_SUFFIXES,
    builtin_map_names,
    load_map,
    load_yaml,
    maps_dir,
    save_ros,
)

log = logging.getLogger("soda.server")

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    map TEXT NOT NULL,
    seed INTEGER NOT NULL,
    config TEXT NOT NULL,
    speed TEXT NOT NULL,
    code_version TEXT NOT NULL,
    status TEXT NOT NULL,
    pid INTEGER,
    heartbeat REAL,
    progress TEXT NOT NULL,
    created REAL NOT NULL,
    updated REAL NOT NULL,
    error TEXT,
    name TEXT,
    tags TEXT NOT NULL DEFAULT '[]'
);
CREATE TABLE IF NOT EXISTS metrics (
    run_id TEXT NOT NULL,
    step INTEGER NOT NULL,
    episode INTEGER NOT NULL,
    key TEXT NOT NULL,
    value REAL
);
CREATE INDEX IF NOT EXISTS metrics_run ON metrics (run_id, key, step);
"""

ADDED_COLUMNS = {"name": "TEXT", "tags": "TEXT NOT NULL DEFAULT '[]'"}
"""Columns of ``runs`` added after the first release: added to an older database on opening."""

UNFINISHED = ("queued", "running", "paused")
VERSIONS_DIR = ".versions"  # DATA/maps/.versions/NAME.N.yaml + .pgm: overwritten user maps


def code_version() -> str:
    """``soda.__version__`` plus ``+g<short revision>`` when the package sits in a git checkout."""
    root = Path(soda.__file__).resolve().parents[1]
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return f"{soda.__version__}+g{rev}" if rev else soda.__version__


class Store:
    """Run rows and metrics in ``data_dir/lab.sqlite``; run folders under ``data_dir/runs``."""

    def __init__(self, data_dir: str | Path) -> None:
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        (self.data_dir / "runs").mkdir(exist_ok=True)
        (self.data_dir / "maps").mkdir(exist_ok=True)
        self.path = self.data_dir / "lab.sqlite"
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute("PRAGMA busy_timeout=5000")
        self._db.executescript(SCHEMA)
        self._migrate()
        self.code_version = code_version()

    def _migrate(self) -> None:
        """Add the columns an older ``lab.sqlite`` lacks (``ADDED_COLUMNS``); rows keep theirs."""
        have = {r["name"] for r in self._db.execute("PRAGMA table_info(runs)")}
        for col, decl in ADDED_COLUMNS.items():
            if col not in have:
                self._db.execute(f"ALTER TABLE runs ADD COLUMN {col} {decl}")

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def run_dir(self, run_id: str) -> Path:
        return self.data_dir / "runs" / run_id

    # -- runs ---------------------------------------------------------------------------
    def insert_run(
        self,
        run_id: str,
        kind: str,
        map_name: str,
        seed: int,
        config: dict,
        speed: str,
        name: str | None = None,
        tags: Iterable[str] = (),
    ) -> dict[str, Any]:
        now = time.time()
        progress = {"steps": 0, "episodes": 0, "total": config.get("steps"), "checkpoint_step": 0}
        with self._lock:
            self._db.execute(
                "INSERT INTO runs (id, kind, map, seed, config, speed, code_version, status, pid,"
                " heartbeat, progress, created, updated, error, name, tags)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, 'queued', NULL, NULL, ?, ?, ?, NULL, ?, ?)",
                (
                    run_id,
                    kind,
                    map_name,
                    int(seed),
                    json.dumps(config),
                    speed,
                    self.code_version,
                    json.dumps(progress),
                    now,
                    now,
                    name,
                    json.dumps(list(tags)),
                ),
            )
        row = self.get_run(run_id)
        assert row is not None
        return row

    def delete_run(self, run_id: str) -> None:
        with self._lock:
            self._db.execute("DELETE FROM runs WHERE id = ?", (run_id,))
            self._db.execute("DELETE FROM metrics WHERE run_id = ?", (run_id,))

    def set_labels(
        self,
        run_id: str,
        name: str | None = None,
        tags: Iterable[str] | None = None,
        *,
        set_name: bool = True,
    ) -> None:
        """Set a run's ``name`` (when ``set_name``; None clears it) and ``tags`` (when given)."""
        fields: dict[str, Any] = {}
        if set_name:
            fields["name"] = name
        if tags is not None:
            fields["tags"] = json.dumps(list(tags))
        self.update_run(run_id, **fields)

    def update_run(self, run_id: str, **fields: Any) -> None:
        """Set columns; ``progress`` is merged into the stored JSON, not replaced."""
        if not fields:
            return
        with self._lock:
            if "progress" in fields:
                cur = self._db.execute("SELECT progress FROM runs WHERE id = ?", (run_id,))
                row = cur.fetchone()
                merged = json.loads(row["progress"]) if row else {}
                merged.update(fields["progress"])
                fields["progress"] = json.dumps(merged)
            fields["updated"] = time.time()
            cols = ", ".join(f"{k} = ?" for k in fields)
            self._db.execute(f"UPDATE runs SET {cols} WHERE id = ?", (*fields.values(), run_id))

    def get_run(self, run_id: str) -> dict[str, Any] | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return _row(row) if row else None

    def list_runs(self) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._db.execute("SELECT * FROM runs ORDER BY created DESC").fetchall()
        return [_row(r) for r in rows]

    def runs_using_map(self, map_name: str, statuses: Iterable[str]) -> list[str]:
        statuses = tuple(statuses)
        marks = ",".join("?" for _ in statuses)
        with self._lock:
            rows = self._db.execute(
                f"SELECT id FROM runs WHERE map = ? AND status IN ({marks})",
                (map_name, *statuses),
            ).fetchall()
        return [r["id"] for r in rows]

    def recover(self) -> list[str]:
        """Mark every unfinished row ``interrupted`` (its worker is gone); returns their ids."""
        marks = ",".join("?" for _ in UNFINISHED)
        with self._lock:
            rows = self._db.execute(
                f"SELECT id FROM runs WHERE status IN ({marks})", UNFINISHED
            ).fetchall()
            ids = [r["id"] for r in rows]
            self._db.execute(
                f"UPDATE runs SET status = 'interrupted', pid = NULL, updated = ?"
                f" WHERE status IN ({marks})",
                (time.time(), *UNFINISHED),
            )
        return ids

    # -- metrics ------------------------------------------------------------------------
    def add_metrics(self, run_id: str, rows: Iterable[dict[str, Any]]) -> None:
        """Rows ``{"step", "episode", "key", "value"}``."""
        data = [
            (run_id, int(r["step"]), int(r.get("episode", 0)), str(r["key"]), _real(r["value"]))
            for r in rows
        ]
        if not data:
            return
        with self._lock:
            self._db.execute("BEGIN")
            self._db.executemany(
                "INSERT INTO metrics (run_id, step, episode, key, value) VALUES (?, ?, ?, ?, ?)",
                data,
            )
            self._db.execute("COMMIT")

    def drop_metrics_after(self, run_id: str, step: int) -> None:
        """Forget rows past a checkpoint (a resumed run writes them again)."""
        with self._lock:
            self._db.execute("DELETE FROM metrics WHERE run_id = ? AND step > ?", (run_id, step))

    def metrics(self, run_id: str, key: str | None = None) -> list[dict[str, Any]]:
        q = "SELECT step, episode, key, value FROM metrics WHERE run_id = ?"
        args: tuple = (run_id,)
        if key is not None:
            q += " AND key = ?"
            args = (run_id, key)
        with self._lock:
            rows = self._db.execute(q + " ORDER BY rowid", args).fetchall()
        return [dict(r) for r in rows]


def _real(v: Any) -> float | None:
    if v is None:
        return None
    f = float(v)
    return f if f == f and abs(f) != float("inf") else None


def _row(row: sqlite3.Row) -> dict[str, Any]:
    d = dict(row)
    d["config"] = json.loads(d["config"])
    d["progress"] = json.loads(d["progress"])
    d["tags"] = json.loads(d.get("tags") or "[]")
    return d


# ------------------------------------------------------------------------------------------
# Maps
# ------------------------------------------------------------------------------------------


class MapConflict(ApiError):
    """An upload or deletion that would touch a map it may not (HTTP 403 or 409)."""


class MapFieldError(ApiError, ValueError):
    """A bad upload field: ``field`` names it (HTTP 422)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(422, message, ["body", field])
        self.field = field


class MapStore:
    """Built-in maps plus the user's, stored as ROS YAML + PGM in ``folder``."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        # name -> (mtime, the grid or why it cannot be read): a bad file costs one read.
        self._cache: dict[str, tuple[float, OccupancyGrid | MapError]] = {}
        self._lock = threading.Lock()
        self._save_lock = threading.Lock()

    # -- names --------------------------------------------------------------------------
    @staticmethod
    def valid_name(name: str) -> bool:
        return bool(re.fullmatch(MAP_NAME_PATTERN, name or ""))

    def builtin_names(self) -> list[str]:
        return builtin_map_names()

    def user_names(self) -> list[str]:
        return sorted(p.stem for p in self.folder.glob("*.yaml") if self.valid_name(p.stem))

    def names(self) -> list[str]:
        builtin = self.builtin_names()
        return builtin + [n for n in self.user_names() if n not in builtin]

    def case_clash(self, name: str) -> str | None:
        """An existing map whose name is ``name`` but for letter case ('TMaze' vs 'tmaze')."""
        low = name.lower()
        return next((n for n in self.names() if n.lower() == low and n != name), None)

    def resolve(self, name: str) -> tuple[str, str] | None:
        """(what ``load_map`` takes, the map's name), or None for an unknown map."""
        if not isinstance(name, str) or not self.valid_name(name):
            return None
        if name in self.builtin_names():
            return name, name
        path = self.folder / f"{name}.yaml"
        return (str(path), name) if path.is_file() else None

    def load(self, name: str) -> OccupancyGrid:
        found = self.resolve(name)
        if found is None:
            raise KeyError(name)
        spec, _ = found
        # Built-ins are cached for the server's life; a user map until its file changes.
        try:
            mtime = 0.0 if spec == name else Path(spec).stat().st_mtime
        except OSError:
            raise KeyError(name) from None
        with self._lock:
            hit = self._cache.get(name)
        if hit is None or hit[0] != mtime:
            try:
                found_grid: OccupancyGrid | MapError = load_map(spec, name=name)
            except MapError as exc:
                found_grid = MapError(self.hide_paths(str(exc)))
                log.warning("map %r cannot be read, left out of the list: %s", name, found_grid)
            hit = (mtime, found_grid)
            with self._lock:
                self._cache[name] = hit
        if isinstance(hit[1], MapError):
            raise hit[1]
        return hit[1]

    def hide_paths(self, text: str) -> str:
        """``text`` with the server's folders left out (replies never name server paths)."""
        for folder in (self.folder, maps_dir()):
            for form in {str(folder), str(folder.resolve())}:
                text = text.replace(form + os.sep, "")
        return text

    def listing(self) -> tuple[list[dict[str, Any]], list[dict[str, str]]]:
        """(info of every readable map, ``{"name", "error"}`` of every map that is not)."""
        out, skipped = [], []
        for name in self.names():
            try:
                out.append(self.info(name))
            except KeyError:
                continue  # deleted meanwhile
            except MapError as exc:
                skipped.append({"name": name, "error": str(exc)})
        return out, skipped

    def info(self, name: str) -> dict[str, Any]:
        g = self.load(name)
        meta = g.meta
        return {
            "name": name,
            "builtin": name in self.builtin_names(),
            "width_m": round(g.width_m, 6),
            "height_m": round(g.height_m, 6),
            "resolution": g.resolution,
            "cells": [g.cols, g.rows],
            "origin": [g.origin[0], g.origin[1]],
            "targets": _points(meta.get("targets"), 2),
            "starts": _points(meta.get("starts"), 3),
            "tasks": _tasks(meta.get("tasks")),
            "description": str(meta.get("description", "")),
        }

    # -- upload, delete -----------------------------------------------------------------
    def save_upload(
        self,
        name: str,
        image: bytes,
        image_filename: str,
        yaml_text: bytes | None = None,
        yaml_filename: str = "map.yaml",
        resolution: float | None = None,
        overwrite: bool = False,
    ) -> dict[str, Any]:
        """Check and store an uploaded map; all or nothing. Raises MapFieldError, MapError,
        MapConflict. An overwritten user map is kept as a version (``versions``)."""
        self._check_target_name(name, overwrite)
        grid = self.parse_upload(name, image, image_filename, yaml_text, yaml_filename, resolution)
        return self.save_grid(name, grid, overwrite=overwrite)

    def parse_upload(
        self,
        name: str,
        image: bytes,
        image_filename: str,
        yaml_text: bytes | None = None,
        yaml_filename: str = "map.yaml",
        resolution: float | None = None,
        world_text: bytes | None = None,
        world_filename: str = "map.world",
    ) -> OccupancyGrid:
        """Read an uploaded map without storing it: a ROS YAML + image, a Stage ``.world`` +
        its floorplan bitmap, or a bare image + resolution. Raises MapFieldError, MapError
        (messages name the uploaded files, never the temporary folder).

        A Stage world names its bitmap by a path that the upload cannot recreate: the
        uploaded image is read as its floorplan's bitmap, whatever path (quoted or not,
        absolute or relative) the world names; no other file is ever opened, and no
        server path appears in the grid's meta or in an error."""
        suffix = Path(image_filename or "").suffix.lower()
        if suffix not in IMAGE_SUFFIXES:
            raise MapFieldError(
                "image",
                f"image file {image_filename!r} has no image suffix: expected one of {', '.join(IMAGE_SUFFIXES)}",
            )
        if not image:
            raise MapFieldError("image", "the image file is empty")
        if resolution is not None and not (math.isfinite(resolution) and resolution > 0):
            raise MapFieldError(
                "resolution",
                f"resolution must be a positive number of metres per pixel, got {resolution}",
            )
        if yaml_text is not None and world_text is not None:
            raise MapFieldError("world", "send a ROS YAML or a Stage world, not both")
        tmp = self.folder / f".upload-{secrets.token_hex(6)}"
        tmp.mkdir()
        try:
            # Under the uploaded file's own (cleaned) name, so notes read as the user's file.
            local = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(image_filename).name).lstrip(".")
            img_path = tmp / (local if local.lower().endswith(suffix) else f"image{suffix}")
            img_path.write_bytes(image)
            names = {str(img_path): image_filename}
            if yaml_text is not None:
                try:
                    doc = load_yaml(yaml_text, yaml_filename)
                except MapError as exc:
                    raise MapFieldError("yaml", str(exc)) from None
                if not isinstance(doc, dict):
                    raise MapFieldError(
                        "yaml",
                        f"{yaml_filename} must be a mapping with 'image' and 'resolution' keys",
                    )
                # The image is the uploaded file, whatever path the YAML names.
                doc["image"] = img_path.name
                yaml_path = tmp / "map.yaml"
                yaml_path.write_text(yaml.safe_dump(doc, sort_keys=False))
                names[str(yaml_path)] = yaml_filename
                spec, res, bitmap = yaml_path, None, None
            elif world_text is not None:
                try:
                    text = world_text.decode("utf-8")
                except UnicodeDecodeError:
                    raise MapFieldError(
                        "world", f"{world_filename} is not a text file (not UTF-8)"
                    ) from None
                world_path = tmp / "map.world"
                world_path.write_text(text)
                names[str(world_path)] = world_filename
                spec, res, bitmap = world_path, resolution, img_path
            else:
                if resolution is None:
                    raise MapFieldError(
                        "resolution",
                        "a bare image needs its resolution (metres per pixel), or send the ROS YAML too",
                    )
                spec, res, bitmap = img_path, resolution, None
            try:
                grid = load_map(spec, resolution=res, name=name, stage_bitmap=bitmap)
            except MapError as exc:
                raise MapError(_shown(str(exc), names, tmp)) from None
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        for key in ("source", "load_options"):
            grid.meta.pop(key, None)
        grid.meta = _shown(grid.meta, names, tmp)
        grid.meta["name"] = name
        # The editor's size limits hold for every way a map comes in (one limit everywhere).
        size = map_checks.check_size(grid.rows, grid.cols, grid.resolution)
        if size:
            raise MapFieldError("image", "; ".join(p.msg for p in size))
        return grid

    # -- saving with versions -----------------------------------------------------------
    def _check_target_name(self, name: str, overwrite: bool) -> None:
        if not self.valid_name(name):
            raise MapFieldError(
                "name",
                f"map name {name!r} is not allowed: use 1-64 letters, digits, '_' or '-', "
                "starting with a letter or digit (no dots, slashes or spaces)",
            )
        if name in self.builtin_names():
            raise MapConflict(409, f"'{name}' is a built-in map: it cannot be replaced")
        other = self.case_clash(name)
        if other is not None:
            raise MapConflict(
                409,
                f"map name '{name}' differs from the existing map '{other}' only in letter case: choose another name",
            )
        if (self.folder / f"{name}.yaml").exists() and not overwrite:
            raise MapConflict(
                409, f"a user map '{name}' exists already (send overwrite=true to replace it)"
            )

    @property
    def versions_folder(self) -> Path:
        return self.folder / VERSIONS_DIR

    def save_grid(self, name: str, grid: OccupancyGrid, overwrite: bool = False) -> dict[str, Any]:
        """Store ``grid`` as the user map ``name`` (ROS YAML + PGM); all or nothing.

        The new files are written beside the old ones under temporary names, then renamed
        over them (image first, YAML last: a map is listed only once its YAML is in place),
        so a failed save leaves the old map as it was. An overwritten map is first copied to
        ``versions_folder/NAME.N.yaml`` + ``.pgm`` (N = 1, 2, ...). Answers ``info(name)``
        plus ``previous_version`` (N, or None for a new map). Raises MapFieldError,
        MapConflict (403 built-in, 409 exists), MapError."""
        if name in self.builtin_names():
            raise MapConflict(
                403,
                f"'{name}' is a built-in map: it cannot be replaced; save your copy under another name",
            )
        self._check_target_name(name, overwrite)
        grid = grid.copy()
        grid.meta["name"] = name
        with self._save_lock:
            tmp = self.folder / f".save-{secrets.token_hex(6)}"
            tmp.mkdir()
            try:
                out = save_ros(grid, tmp / f"{name}.yaml")
                previous = self._keep_version(name)
                os.replace(out.with_suffix(".pgm"), self.folder / f"{name}.pgm")
                os.replace(out, self.folder / f"{name}.yaml")
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            with self._lock:
                self._cache.pop(name, None)
        return {**self.info(name), "previous_version": previous}

    def _keep_version(self, name: str) -> int | None:
        """Copy the current user map ``name`` (if any) to the next version number."""
        yaml_path = self.folder / f"{name}.yaml"
        if not yaml_path.is_file():
            return None
        doc = load_yaml(yaml_path.read_text(encoding="utf-8"), yaml_path.name)
        image = self.folder / str(doc.get("image", f"{name}.pgm"))
        n = max((v["version"] for v in self.versions(name)), default=0) + 1
        folder = self.versions_folder
        folder.mkdir(exist_ok=True)
        stem = f"{name}.{n}"
        shutil.copyfile(image, folder / f"{stem}{image.suffix}")
        doc["image"] = f"{stem}{image.suffix}"
        tmp = folder / f".{stem}.yaml.tmp"
        tmp.write_text(yaml.safe_dump(doc, sort_keys=False, allow_unicode=True), encoding="utf-8")
        os.replace(tmp, folder / f"{stem}.yaml")
        return n

    def versions(self, name: str) -> list[dict[str, Any]]:
        """The kept versions of user map ``name``, oldest first: ``{"version", "saved"}``
        (``saved``: epoch s when it was replaced)."""
        if not self.valid_name(name):
            return []
        out = []
        for p in self.versions_folder.glob(f"{name}.*.yaml"):
            n = p.name[len(name) + 1 : -len(".yaml")]
            if n.isdigit():
                out.append({"version": int(n), "saved": p.stat().st_mtime})
        return sorted(out, key=lambda v: v["version"])

    def files(self, name: str, version: int | None = None) -> tuple[Path, Path] | None:
        """(YAML, image) of a map (a built-in, a user map, or one of its versions)."""
        if not self.valid_name(name):
            return None
        if version is not None:
            yaml_path = self.versions_folder / f"{name}.{int(version)}.yaml"
        else:
            found = self.resolve(name)
            if found is None:
                return None
            yaml_path = maps_dir() / f"{name}.yaml" if found[0] == name else Path(found[0])
        if not yaml_path.is_file():
            return None
        try:
            doc = load_yaml(yaml_path.read_text(encoding="utf-8"), yaml_path.name)
        except (MapError, OSError, UnicodeDecodeError):
            return None
        if not isinstance(doc, dict) or not isinstance(doc.get("image"), str):
            return None
        image = yaml_path.parent / doc["image"]
        return (yaml_path, image) if image.is_file() else None

    def delete(self, name: str) -> None:
        if name in self.builtin_names():
            raise MapConflict(403, f"'{name}' is a built-in map: it cannot be deleted")
        path = self.folder / f"{name}.yaml"
        if not self.valid_name(name) or not path.is_file():
            raise KeyError(name)
        path.unlink()
        for p in self.folder.glob(f"{name}.*"):
            if p.suffix.lower() in (".pgm", ".png"):
                p.unlink(missing_ok=True)
        with self._lock:
            self._cache.pop(name, None)


def _shown(value: Any, names: dict[str, str], tmp: Path) -> Any:
    """``value`` (a message, or meta: dicts, lists, strings) with the upload's temporary
    paths replaced by the names of the files as they were uploaded."""
    if isinstance(value, dict):
        return {k: _shown(v, names, tmp) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_shown(v, names, tmp) for v in value]
    if not isinstance(value, str):
        return value
    for path, shown in sorted(names.items(), key=lambda kv: -len(kv[0])):
        value = value.replace(path, shown)
    return value.replace(str(tmp) + os.sep, "").replace(str(tmp), "")


def grid_rle(grid: OccupancyGrid) -> dict[str, Any]:
    """Run-length code of the cells, row-major from the bottom row (row 0 = smallest y)."""
    flat = grid.cells.ravel()
    starts = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1])
    counts = np.diff(np.concatenate([starts, [flat.size]]))
    rle = np.empty(2 * starts.size, dtype=np.int64)
    rle[0::2] = flat[starts]
    rle[1::2] = counts
    return {
        "encoding": "rle",
        "rows": grid.rows,
        "cols": grid.cols,
        "order": "row-major, row 0 at the bottom (y = origin y), col 0 at the left",
        "values": {"free": FREE, "occupied": OCCUPIED, "unknown": UNKNOWN},
        "rle": rle.tolist(),
    }


def grid_png(grid: OccupancyGrid) -> bytes:
    """The map as a PNG in ROS's trinary grey levels (254 free, 0 occupied, 205 unknown),
    top row first as images are."""
    import io

    from PIL import Image

    pixels = np.full(grid.cells.shape, 254, dtype=np.uint8)
    pixels[grid.cells == OCCUPIED] = 0
    pixels[grid.cells == UNKNOWN] = 205
    buf = io.BytesIO()
    Image.fromarray(pixels[::-1]).save(buf, format="PNG")
    return buf.getvalue()


def _tasks(raw: Any) -> list[list[str]]:
    """The meta's ``tasks`` as [start, goal] name pairs (anything else is left out)."""
    if not isinstance(raw, list):
        return []
    return [[str(t[0]), str(t[1])] for t in raw if isinstance(t, list | tuple) and len(t) == 2]


def _points(raw: Any, n: int) -> dict[str, list[float]]:
    """name -> n numbers from a map's meta; entries of another shape are left out."""
    out: dict[str, list[float]] = {}
    if not isinstance(raw, dict):
        return out
    for key, value in raw.items():
        if isinstance(value, list | tuple) and len(value) == n:
            try:
                nums = [float(v) for v in value]
            except (TypeError, ValueError):
                continue
            if all(math.isfinite(v) for v in nums):
                out[str(key)] = nums
    return out
