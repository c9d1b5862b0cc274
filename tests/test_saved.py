"""The saved-learner file pair (``soda.learn.saved``), on a parameter dataclass of its own;
the GNG's and the Sarsa table's own ``load`` errors are in test_gng.py and test_sarsa.py."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from soda.learn.saved import pair_paths, read_pair, write_pair


@dataclass(frozen=True)
class Toy:
    rate: float = 0.5

    def __post_init__(self) -> None:
        if not 0 <= self.rate <= 1:
            raise ValueError(f"rate must be in [0, 1], got {self.rate}")


class ToyError(ValueError):
    pass


def _read(path):
    return read_pair(
        path,
        what="a saved toy",
        error=ToyError,
        format_name="toy",
        version=2,
        keys=("n",),
        params_type=Toy,
        arrays=("x",),
    )


def _write(path, **meta):
    doc = {"format": "toy", "format_version": 2, "params": {"rate": 0.25}, "n": 3, **meta}
    return write_pair(path, doc, {"x": np.arange(3.0), "format_version": np.int64(2)})


def test_pair_paths_from_any_of_the_three_names(tmp_path):
    want = (tmp_path / "a.b.json", tmp_path / "a.b.npz")
    for name in ("a.b", "a.b.json", "a.b.npz"):
        assert pair_paths(tmp_path / name) == want


def test_round_trip_and_the_arrays_key_after_the_version(tmp_path):
    npz = _write(tmp_path / "t")
    assert npz == tmp_path / "t.npz"
    keys = list(json.loads((tmp_path / "t.json").read_text()))
    assert keys == ["format", "format_version", "arrays", "params", "n"]
    json_path, npz_path, meta, params, arrays = _read(tmp_path / "t.json")
    assert (json_path, npz_path) == pair_paths(tmp_path / "t")
    assert meta["n"] == 3 and meta["arrays"] == "t.npz" and params == Toy(0.25)
    assert list(arrays) == ["x"] and arrays["x"].tolist() == [0.0, 1.0, 2.0]


def test_metadata_that_is_not_json_writes_nothing(tmp_path):
    with pytest.raises(TypeError):
        _write(tmp_path / "t", n=object())
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.update(format="other"), "format is 'other', expected 'toy'"),
        (lambda d: d.update(format_version=1), "format_version 1 is not supported"),
        (lambda d: d.pop("n"), "missing key 'n'"),
        (lambda d: d.pop("params"), "missing key 'params'"),
        (lambda d: d["params"].update(speed=1), "params has unknown entries ['speed']"),
        (lambda d: d["params"].update(rate=2.0), "bad params: rate must be in [0, 1]"),
    ],
)
def test_bad_metadata_names_the_problem(tmp_path, change, message):
    _write(tmp_path / "t")
    doc = json.loads((tmp_path / "t.json").read_text())
    change(doc)
    (tmp_path / "t.json").write_text(json.dumps(doc))
    with pytest.raises(ToyError, match=r"t\.json: ") as err:
        _read(tmp_path / "t")
    assert message in str(err.value)


def test_bad_files_name_the_problem(tmp_path):
    with pytest.raises(ToyError, match=r"t\.json: file not found \(a saved toy is NAME"):
        _read(tmp_path / "t")
    _write(tmp_path / "t")
    (tmp_path / "t.json").write_text("[1, 2]")
    with pytest.raises(ToyError, match="expected a JSON object, got list"):
        _read(tmp_path / "t")
    _write(tmp_path / "t")
    (tmp_path / "t.npz").write_bytes(b"not a zip")
    with pytest.raises(ToyError, match=r"t\.npz: not a readable npz archive"):
        _read(tmp_path / "t")
    _write(tmp_path / "t")
    np.savez(tmp_path / "t.npz", x=np.zeros(1), format_version=np.int64(1))
    with pytest.raises(ToyError, match="array format_version differs from the JSON's"):
        _read(tmp_path / "t")
    np.savez(tmp_path / "t.npz", format_version=np.int64(2))
    with pytest.raises(ToyError, match=r"missing arrays \['x'\]"):
        _read(tmp_path / "t")
