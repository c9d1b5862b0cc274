"""The installable package: the wheel `python -m build` makes works outside the source tree."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import textwrap
import tomllib
from pathlib import Path

import pytest
from setuptools import find_packages

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())

BUILD_TIMEOUT_S = 300
"""Building the wheel (an isolated build fetches setuptools: about 10 s here)."""
RUN_TIMEOUT_S = 300
"""The check script in the new venv (numba compiles the kernels it uses: about 30 s)."""

CHECK = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    import gymnasium as gym
    import soda  # registers the ids; nothing else is imported by hand
    from gymnasium.utils.env_checker import check_env

    site = Path(sys.argv[1]).resolve()
    assert Path(soda.__file__).resolve().is_relative_to(site), soda.__file__
    from soda.sim.mapio import builtin_map_names, maps_dir
    assert maps_dir().resolve() == site / "soda" / "_maps", maps_dir()
    assert builtin_map_names() == ["aces4", "tmaze"], builtin_map_names()

    env = gym.make("soda/TMaze-v0")
    assert env.spec.max_episode_steps == 10_000
    check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(0)
    assert reward == -1.0 and "is_success" in info

    from soda.learn.explore import ExploreConfig, explore
    from soda.sim.mapio import load_map
    gng = explore(load_map("tmaze"), ExploreConfig(steps=5_000, seed=0)).gng
    path = gng.save(Path(sys.argv[2]) / "gng")
    a1 = gym.make("soda/TMaze-A1-v0", gng=path)
    assert a1.spec.max_episode_steps == 10_000
    check_env(a1.unwrapped)
    a1.reset(seed=0)
    obs, reward, terminated, truncated, info = a1.step(0)
    assert info["tau"] >= 1 and reward == sum(info["rewards"])
    # The lab installs as soda_lab (never a generic top-level "server"), with its pages.
    assert not (site / "server").exists()
    assert (site / "soda_lab" / "app.py").is_file()
    assert (site / "soda_lab" / "web_assets" / "index.html").is_file()
    print("wheel ok", soda.__file__)
    """
)


def test_every_package_folder_is_in_the_wheel_list():
    """``[tool.setuptools] packages`` is written out (soda._maps is mapped from maps/): a new
    package folder must be added there, or the wheel would silently lack it."""
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    found = set(find_packages(ROOT, include=["soda*"]))
    # The lab's folder server/ installs as soda_lab (a name that cannot collide).
    found |= {
        "soda_lab" + p.removeprefix("server") for p in find_packages(ROOT, include=["server*"])
    }
    assert found | {"soda._maps", "soda_lab.web_assets"} == listed
    assert PYPROJECT["tool"]["setuptools"]["package-dir"] == {
        "soda._maps": "maps",
        "soda_lab": "server",
        "soda_lab.web_assets": "web_assets",
    }


def test_core_dependencies_leave_the_lab_out():
    core = " ".join(PYPROJECT["project"]["dependencies"])
    for lab_only in ("fastapi", "uvicorn", "viser", "websockets", "pymunk"):
        assert lab_only not in core
    assert "gymnasium>=1.1" in core  # AutoresetMode (soda.sim.env) is from gymnasium 1.1
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert any(d.startswith("fastapi") for d in extras["lab"])
    assert "soda-lab[lab]" in extras["dev"] and any(d.startswith("pymunk") for d in extras["dev"])


def test_wheel_installs_and_the_envs_work_outside_the_tree(tmp_path):
    """``python -m build`` -> a new venv -> ``import soda`` from a folder outside the tree.

    The venv gets the wheel alone (``--no-deps``); its dependencies come from this
    interpreter's site-packages through a ``.pth`` line (a plain path: the editable
    install's own ``.pth`` hook there is not run, so the checkout is not importable), which
    keeps the test offline apart from the build backend and bounded in time.
    """
    pytest.importorskip("build")
    # Nothing of the checkout on the path (a test run sets PYTHONPATH to it).
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SODA_MAPS_DIR")}
    env["SODA_GNG_CACHE"] = str(tmp_path / "gng-cache")
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(dist), str(ROOT)],
        check=True,
        capture_output=True,
        timeout=BUILD_TIMEOUT_S,
        env=env,
    )
    (wheel,) = dist.glob("soda_lab-*.whl")
    venv = tmp_path / "venv"
    subprocess.run(
        [sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120, env=env
    )
    py = venv / "bin" / "python"
    site = Path(
        subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
            check=True,
            capture_output=True,
            text=True,
            env=env,
        ).stdout.strip()
    )
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(py),
            "install",
            "--no-deps",
            "-q",
            str(wheel),
        ],
        check=True,
        capture_output=True,
        timeout=120,
        env=env,
    )
    # After the install (else pip would find soda-lab there already and skip the wheel).
    (site / "outer-dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    res = subprocess.run(
        [str(py), "-c", CHECK, str(site), str(outside)],
        cwd=outside,
        env=env,
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "wheel ok" in res.stdout
