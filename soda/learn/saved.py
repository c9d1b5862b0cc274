"""The saved-learner file pair: ``NAME.json`` (metadata) beside ``NAME.npz`` (arrays).

A GNG (``gng.HomeostaticGNG.save``) and a Sarsa(lambda) table (``sarsa.SarsaLambda.save``)
are written this way, and read back through ``read_pair``, which checks what every such
pair needs and names the first problem it finds in the caller's error type: a missing
file, JSON that does not parse or is not an object, another format or version, a missing
key, parameters that are not the parameter dataclass's, an npz that is not readable or
lacks an array, and an npz whose ``format_version`` differs from the JSON's. What is
particular to one learner (its shapes and values) stays in its own ``load``.

The npz is written first and the JSON last, so a pair whose JSON exists was completely
written; the JSON text is made before either file, so metadata that cannot be written as
JSON fails with nothing on disk.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np


def pair_paths(path: str | Path) -> tuple[Path, Path]:
    """``(NAME.json, NAME.npz)`` of ``path`` given as ``NAME``, ``NAME.npz`` or ``NAME.json``."""
    p = Path(path)
    base = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return base.with_name(base.name + ".json"), base.with_name(base.name + ".npz")


def write_pair(
    path: str | Path, meta: dict[str, Any], arrays: dict[str, Any], *, indent: int | None = None
) -> Path:
    """Write ``meta`` (``"arrays"``, the npz's file name, added after its
    ``format_version``) and ``arrays``; returns the npz path. ``arrays`` must hold ``format_version``, as ``read_pair`` checks."""
    json_path, npz_path = pair_paths(path)
    doc: dict[str, Any] = {}
    for key, value in meta.items():  # "arrays" right after "format_version"
        doc[key] = value
        if key == "format_version":
            doc["arrays"] = npz_path.name
    text = json.dumps(doc, indent=indent)
    with open(npz_path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    json_path.write_text(text + "\n")
    return npz_path


def read_pair(
    path: str | Path,
    *,
    what: str,
    error: type[Exception],
    format_name: str,
    version: int,
    keys: tuple[str, ...],
    params_type: type,
    arrays: tuple[str, ...],
) -> tuple[Path, Path, dict[str, Any], Any, dict[str, np.ndarray]]:
    """Read and check a pair ``write_pair`` wrote: ``(json_path, npz_path, meta, params,
    arrays)``, ``params`` being ``params_type(**meta["params"])`` and ``arrays`` the named
    arrays (``format_version`` checked and left out).

    ``what`` names the thing in the missing-file message ("a saved GNG"); ``keys`` are the
    metadata keys besides ``params`` that must be there. Raises ``error`` with the path and
    what is wrong."""
    json_path, npz_path = pair_paths(path)
    for p in (json_path, npz_path):
        if not p.is_file():
            raise error(f"{p}: file not found ({what} is NAME.json + NAME.npz)")
    try:
        meta = json.loads(json_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{json_path}: not readable JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise error(f"{json_path}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("format") != format_name:
        raise error(f"{json_path}: format is {meta.get('format')!r}, expected {format_name!r}")
    if meta.get("format_version") != version:
        raise error(
            f"{json_path}: format_version {meta.get('format_version')!r} is not supported "
            f"(this code reads version {version})"
        )
    for key in ("params", *keys):
        if key not in meta:
            raise error(f"{json_path}: missing key {key!r}")
    raw = meta["params"]
    known = {f.name for f in fields(params_type)}
    if not isinstance(raw, dict) or set(raw) - known:
        extra = sorted(set(raw) - known) if isinstance(raw, dict) else raw
        raise error(f"{json_path}: params has unknown entries {extra!r}")
    try:
        params = params_type(**raw)
    except (TypeError, ValueError) as exc:
        raise error(f"{json_path}: bad params: {exc}") from None
    required = (*arrays, "format_version")
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            missing = [k for k in required if k not in z.files]
            if missing:
                raise error(f"{npz_path}: missing arrays {missing}")
            out = {k: z[k] for k in required}
    except error:
        raise
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, KeyError) as exc:
        raise error(
            f"{npz_path}: not a readable npz archive (corrupted or truncated?): {exc}"
        ) from None
    if int(np.asarray(out.pop("format_version")).reshape(-1)[0]) != version:
        raise error(f"{npz_path}: array format_version differs from the JSON's")
    return json_path, npz_path, meta, params, out
