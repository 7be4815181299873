"""The built wheel is self-contained and runs outside the repo, task specs and assets included.

Slow (builds a wheel, makes a venv): run with ``pytest -m slow tests/test_wheel.py``.

The wheel is built from a copy of the files git would ship (tracked plus untracked-but-not-ignored;
empty directories never travel), so a file that only exists in this working tree cannot make it
pass. It is installed with ``--no-deps`` into a fresh venv that sees the dev venv's heavy
dependencies through a ``.pth`` line pointing at a filtered mirror of the dev site-packages: every
entry except haco_bench's own (dist-info, editable ``.pth`` files and finders), so the wheel is the
only haco_bench the child can import.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# Top-level entries of the dev site-packages that belong to this project (regular or editable
# install, by setuptools or hatchling); the mirror leaves them out.
_OWN_PREFIXES = ("haco_bench", "haco_policy", "haco-bench", "_haco_bench", "__editable__")

_SMOKE = textwrap.dedent(
    """
    import json, sys
    import gymnasium as gym
    import haco_bench
    import haco_bench.paths

    env = gym.make("HACo/UnscrewCap-v0", cameras=())
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()
    print(json.dumps({
        "file": haco_bench.__file__,
        "tasks_dir": str(haco_bench.paths.tasks_dir()),
        "assets_dir": str(haco_bench.paths.assets_dir()),
        "path": sys.path,
    }))
    """
)


def _shipped_files(repo: Path) -> list[str]:
    """Files (relative to ``repo``) git would ship: tracked plus untracked-but-not-ignored."""
    out = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=repo,
        capture_output=True,
        check=True,
    ).stdout.decode()
    return sorted({p for p in out.split("\0") if p and (repo / p).is_file()})


def _copy_source(dst: Path) -> None:
    try:
        files = _shipped_files(REPO)
    except (OSError, subprocess.CalledProcessError):  # no git / not a checkout: copy the tree
        ignore = shutil.ignore_patterns(
            ".git", ".venv", "__pycache__", "*.pyc", ".pytest_cache", "dist", "build", "*.egg-info"
        )
        shutil.copytree(REPO, dst, ignore=ignore)
        return
    for rel in files:
        target = dst / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, target)


def _site_packages(python: Path) -> list[Path]:
    code = (
        "import json, sysconfig; "
        "print(json.dumps([sysconfig.get_path('purelib'), sysconfig.get_path('platlib')]))"
    )
    out = subprocess.run([str(python), "-c", code], capture_output=True, text=True, check=True)
    return [Path(p) for p in dict.fromkeys(json.loads(out.stdout))]


def _mirror_deps(dev_site: list[Path], mirror: Path) -> None:
    """Symlink every dev site-packages entry except haco_bench's own into ``mirror``."""
    mirror.mkdir()
    for site in dev_site:
        for entry in site.iterdir():
            name = entry.name
            if name.startswith(_OWN_PREFIXES) or name.endswith(".pth") or name == "__pycache__":
                continue
            link = mirror / name
            if not link.exists():
                link.symlink_to(entry, target_is_directory=entry.is_dir())


def _child_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env.pop("VIRTUAL_ENV", None)
    env.setdefault("MUJOCO_GL", "egl")
    return env


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_repo(tmp_path: Path) -> None:
    src, dist, venv, mirror, work = (tmp_path / n for n in ("src", "dist", "venv", "deps", "work"))
    _copy_source(src)

    # Build (isolated: the build env fetches hatchling, as any user's `python -m build` would).
    build = subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(dist), str(src)],
        capture_output=True,
        text=True,
    )
    assert build.returncode == 0, (
        f"wheel build failed:\n{build.stdout[-4000:]}\n{build.stderr[-4000:]}"
    )
    wheels = list(dist.glob("haco_bench-*.whl"))
    assert len(wheels) == 1, wheels
    wheel = wheels[0]

    names = set(zipfile.ZipFile(wheel).namelist())
    for required in (
        "haco_bench/_data/tasks/unscrew_cap.toml",
        "haco_bench/py.typed",
        "haco_bench/__init__.py",
        "haco_bench/paths.py",
        "haco_policy/__init__.py",
    ):
        assert required in names, f"{required} missing from {wheel.name}"
    assert any(n.startswith("haco_bench/_data/assets/") for n in names), (
        f"no haco_bench/_data/assets/ entries in {wheel.name}"
    )
    stray = [n for n in names if n.startswith(("tasks/", "assets/", "tests/"))]
    assert not stray, f"top-level data in the wheel: {stray[:5]}"

    # Fresh venv with the heavy deps visible, but never the dev venv's haco_bench.
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    venv_site = _site_packages(py)
    dev_site = _site_packages(Path(sys.executable))
    assert venv_site != dev_site
    _mirror_deps(dev_site, mirror)
    (venv_site[0] / "_dev_deps.pth").write_text(f"{mirror}\n")

    install = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(py),
            "install",
            "--no-deps",
            "--no-index",
            "--disable-pip-version-check",
            str(wheel),
        ],
        capture_output=True,
        text=True,
        env=_child_env(),
    )
    assert install.returncode == 0, f"pip install failed:\n{install.stdout}\n{install.stderr}"
    assert (venv / "bin" / "haco-bench").exists(), "console script not installed"

    work.mkdir()
    run = subprocess.run(
        [str(py), "-I", "-c", _SMOKE],
        cwd=work,
        capture_output=True,
        text=True,
        env=_child_env(),
        timeout=600,
    )
    assert run.returncode == 0, f"smoke run failed:\n{run.stdout[-4000:]}\n{run.stderr[-4000:]}"
    info = json.loads(run.stdout.strip().splitlines()[-1])

    venv_root = venv.resolve()
    for key in ("file", "tasks_dir", "assets_dir"):
        p = Path(info[key]).resolve()
        assert p.is_relative_to(venv_root), f"{key}={p} is not inside the temp venv {venv_root}"
        assert not p.is_relative_to(REPO), f"{key}={p} comes from the repo checkout"
    tasks = Path(info["tasks_dir"])
    assert (tasks.parent.name, tasks.name) == ("_data", "tasks"), tasks
    assert (tasks / "unscrew_cap.toml").is_file()
    assert str(REPO) not in info["path"], "repo checkout leaked onto the child's sys.path"
