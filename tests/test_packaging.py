"""Packaging: every package folder is installed, no top-level `envs` module leaks out, every
imported third-party module is declared, the tested pins cover the declared ranges, every script
has a console command, and (slow) the built wheel runs those commands outside the checkout with
the configs it ships."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
#: Imported on demand but deliberately undeclared: MS-HAB's env code is not on PyPI (users install
#: it from their own clone; envs/mshab.py names what is missing); the lerobot package pins
#: torch < 2.11, so it cannot be an extra beside torch 2.13 (mopa_rl/data/lerobot_native.py is
#: for environments that have it; the `lerobot` extra reads and writes the format without it).
UNDECLARED_OK = {"mshab", "lerobot"}


def _package_dirs() -> dict[str, Path]:
    """Dotted package name -> folder, following pyproject's package-dir mapping (folders with an
    ``__init__.py``, and under configs/ every folder of YAML files: data-only packages)."""
    cfg = PYPROJECT["tool"]["setuptools"]
    found: dict[str, Path] = {}
    for prefix, folder in cfg["package-dir"].items():
        base = ROOT / folder
        marker = "*.yaml" if prefix == "mopa_rl.configs" else "__init__.py"
        for hit in base.rglob(marker):
            rel = hit.parent.relative_to(base)
            name = ".".join([prefix, *rel.parts]) if rel.parts else prefix
            found[name] = hit.parent
    return found


def _requirements() -> dict[str, list[Requirement]]:
    """``"core"`` and each extra -> its requirements (the self-referencing ``mopa-rl[...]`` left out)."""
    project = PYPROJECT["project"]
    groups = {"core": project["dependencies"], **project["optional-dependencies"]}
    return {
        name: [r for r in map(Requirement, reqs) if canonicalize_name(r.name) != "mopa-rl"]
        for name, reqs in groups.items()
    }


def _pins() -> dict[str, str]:
    """constraints.txt: canonical name -> exact version."""
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not an exact NAME==VERSION pin"
            pins[canonicalize_name(name)] = version
    return pins


def _third_party_imports() -> dict[str, set[str]]:
    """Top-level third-party modules imported anywhere in the installed code -> importing files."""
    found: dict[str, set[str]] = {}
    for folder in ("mopa_rl", "envs", "scripts", "configs"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top not in sys.stdlib_module_names and top not in ("mopa_rl", "__future__"):
                        found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def test_every_package_folder_is_listed_in_pyproject() -> None:
    cfg = PYPROJECT["tool"]["setuptools"]
    listed = set(cfg["packages"])
    on_disk = set(_package_dirs())
    assert on_disk - listed == set(), "add these to [tool.setuptools] packages in pyproject.toml"
    assert listed - on_disk == set(), "these listed packages have no folder with __init__.py"
    assert "envs" not in listed and not any(p.startswith("envs.") for p in listed)


def test_envs_installs_as_mopa_rl_envs() -> None:
    import mopa_rl.configs
    import mopa_rl.envs

    assert Path(mopa_rl.envs.__file__).resolve().parent == ROOT / "envs"
    assert Path(mopa_rl.__file__).resolve().parent == ROOT / "mopa_rl"
    assert Path(mopa_rl.configs.__file__).resolve().parent == ROOT / "configs"


def test_every_imported_package_is_declared() -> None:
    declared = {canonicalize_name(r.name) for reqs in _requirements().values() for r in reqs}
    dists = packages_distributions()
    missing = {}
    for module, files in sorted(_third_party_imports().items()):
        if module in UNDECLARED_OK:
            continue
        names = {canonicalize_name(d) for d in dists.get(module, [])}
        if not names & declared:
            missing[module] = (sorted(names) or ["not installed"], sorted(files)[:3])
    assert not missing, f"declare these in pyproject.toml (module: distributions, files): {missing}"


def test_dependencies_are_ranges_and_constraints_pin_them() -> None:
    pins = _pins()
    for group, reqs in _requirements().items():
        for req in reqs:
            name = canonicalize_name(req.name)
            exact = [s for s in req.specifier if s.operator in ("==", "===")]
            assert not exact, (
                f"pyproject [{group}] {req}: a range, not a pin (pins: constraints.txt)"
            )
            assert req.specifier, f"pyproject [{group}] {req}: give a range (>=tested,<next)"
            assert name in pins, f"constraints.txt lacks a pin for {req.name} ([{group}])"
            assert req.specifier.contains(pins[name], prereleases=True), (
                f"constraints.txt pins {name}=={pins[name]}, outside pyproject's {req}"
            )
    assert pins["torch"] == "2.13.0"  # no local label: matches the CPU and CUDA builds


def test_the_setup_stamp_changes_with_the_constraints(tmp_path: Path) -> None:
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    stamp = re.search(r"^want_stamp\(\) \{.*\}$", setup, re.M)
    assert stamp, "scripts/setup.sh defines no one-line want_stamp()"
    (tmp_path / "scripts").mkdir()
    for name in ("pyproject.toml", "constraints.txt", "scripts/setup.sh"):
        shutil.copy(ROOT / name, tmp_path / name)
    run = [stamp.group(0) + "\nwant_stamp"]
    first = subprocess.run(["bash", "-c", *run], cwd=tmp_path, capture_output=True, text=True)
    with (tmp_path / "constraints.txt").open("a") as f:
        f.write("example-package==1.0\n")
    second = subprocess.run(["bash", "-c", *run], cwd=tmp_path, capture_output=True, text=True)
    assert first.returncode == 0 and len(first.stdout.strip()) == 64
    assert first.stdout != second.stdout
    assert '-c "$CONSTRAINTS" -e ".[dev]"' in setup


def test_every_script_has_a_console_command() -> None:
    commands = PYPROJECT["project"]["scripts"]
    targets = {}
    for command, target in commands.items():
        module, _, func = target.partition(":")
        assert module.startswith("mopa_rl.scripts.") and func == "main", (command, target)
        path = ROOT / "scripts" / f"{module.rsplit('.', 1)[1]}.py"
        assert path.is_file(), f"{command} -> {target}: no {path.relative_to(ROOT)}"
        defs = {n.name for n in ast.parse(path.read_text()).body if isinstance(n, ast.FunctionDef)}
        assert "main" in defs, f"{path.relative_to(ROOT)} has no main() for {command}"
        targets[path.name] = command
    scripts = {p.name for p in (ROOT / "scripts").glob("*.py") if p.name != "__init__.py"}
    assert scripts - set(targets) == set(), "give these scripts a [project.scripts] command"


def test_package_data_covers_every_config() -> None:
    patterns = PYPROJECT["tool"]["setuptools"]["package-data"]["mopa_rl.configs"]
    configs = ROOT / "configs"
    shipped = {p for pattern in patterns for p in configs.glob(pattern)}
    assert set(configs.rglob("*.yaml")) - shipped == set()


def _copy_sources(dest: Path) -> Path:
    """The files a wheel is built from, copied so the build leaves nothing in the checkout."""
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("mopa_rl", "envs", "scripts", "configs"):
        shutil.copytree(ROOT / name, dest / name, ignore=skip)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, dest / name)
    return dest


@pytest.mark.slow
def test_the_wheel_runs_its_commands_outside_the_checkout(tmp_path: Path) -> None:
    src = _copy_sources(tmp_path / "src")
    wheels = tmp_path / "wheels"
    pip = [sys.executable, "-m", "pip"]
    build = [*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(src)]
    subprocess.run(build, check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("mopa_rl-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
    assert {n.split("/")[0] for n in names} == {
        "mopa_rl",
        wheel.name.split("-py")[0] + ".dist-info",
    }
    yamls = {n.removeprefix("mopa_rl/configs/") for n in names if n.endswith(".yaml")}
    assert yamls == {
        p.relative_to(src / "configs").as_posix() for p in (src / "configs").rglob("*.yaml")
    }

    # A fresh venv whose only link to ours is a .pth with our site-packages (the heavy
    # dependencies); .pth files found there are not executed, so the editable install of the
    # checkout stays invisible and `mopa_rl` comes from the wheel.
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True,
    ).stdout.strip()  # fmt: skip
    (Path(site) / "mopa_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    install = [*pip, "--python", str(py), "install", "-q", "--no-deps", "--no-index", str(wheel)]
    subprocess.run(install, check=True, capture_output=True, timeout=300)

    outside = tmp_path / "elsewhere"
    outside.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}:{env['PATH']}"

    def run(*args: str) -> str:
        proc = subprocess.run(
            list(args), cwd=outside, env=env, capture_output=True, text=True, timeout=300
        )
        assert proc.returncode == 0, f"{args}: {proc.stdout[-2000:]}{proc.stderr[-3000:]}"
        return proc.stdout

    where = run(
        str(py),
        "-c",
        "import mopa_rl, mopa_rl.envs, mopa_rl.scripts; from importlib.resources import files; "
        "print(mopa_rl.__file__); print(files('mopa_rl.configs') / 'train.yaml')",
    ).splitlines()
    assert all(line.startswith(site) for line in where), where
    assert "model: mopa_schema, qwen3vl_2b" in run("mopa-train", "--help")
    job = run("mopa-train", "--cfg", "job", "experiment=quickstart", "out=run")
    assert "batch_size: 32" in job and "steps: 4000" in job
    assert "pkg://mopa_rl.configs" in run("mopa-evaluate", "--info", "searchpath")
    assert "checkpoint: null" in run("mopa-evaluate", "--cfg", "job")
    for command in ("mopa-dagger", "mopa-quickstart", "mopa-serve"):
        assert "== Config ==" in run(command, "--help")
    assert "usage: mopa-compare" in run("mopa-compare", "--help")
    # mopa-quickstart's stages: the installed modules, not a checkout's scripts/ folder.
    code = "import mopa_rl.scripts.quickstart as q; print(q.CHECKOUT)"
    assert run(str(py), "-c", code).strip() == "False"
    assert "== Config ==" in run(str(py), "-m", "mopa_rl.scripts.make_demos", "--help")
    assert not list(outside.iterdir())  # --help and --cfg wrote nothing
