"""The declared dependency floors, tested: each lower bound pinned with == in a fresh venv.

    python bench/version_floor.py [--quick] [--pin NAME==VERSION ...] [--torch SPEC] [--venv DIR]

The floors are every `>=` bound of pyproject.toml's `[project].dependencies` and of each extra
but `test` (its tools); each is installed as `==`, with pytest unpinned and torch for SB3's
checks (default: this interpreter's build, `torch==2.13.0+cpu` here, which pip finds on disk;
elsewhere set PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu, or `--torch ''` to
skip SB3's checks), then the checkout with `--no-deps`. In the venv, the whole product, each a
command as a user runs it, with a private cache dir: every module of wayfinder_jax imported,
`wayfinder --help`, `wayfinder demo` (its crop's cache built, the shipped policy's
`load_policy`, the planner-driven eval, the figures), a one-chunk `wayfinder train` on `mini`,
`wayfinder eval` of that trained policy on five `mini` paths, `load_policy` of it; then
pytest over tests/env/test_gymnasium.py, tests/env/test_gymnasium_modes.py,
tests/env/test_gymnax.py and tests/env/test_env.py. `--quick`: no torch, no product run, imports
and test_gymnax.py. `--pin` overrides one floor (to look for a new one); `--venv` builds (or
reuses) the venv in DIR and keeps it. The venv's Python is this interpreter's.
value: tests passed on the floors; baseline: the same tests collected here, at this
interpreter's versions; ratio = value / baseline; `product` says whether every product command
passed. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TESTS = ["tests/env/test_gymnasium.py", "tests/env/test_gymnasium_modes.py",
         "tests/env/test_gymnax.py", "tests/env/test_env.py"]
QUICK_TESTS = ["tests/env/test_gymnax.py"]
FLOOR = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*>=\s*([^,;\s]+)")
IMPORT_CHECK = """
import importlib, importlib.metadata, pkgutil, sys
import wayfinder_jax
for module in pkgutil.walk_packages(wayfinder_jax.__path__, "wayfinder_jax."):
    if not module.name.endswith(".__main__"):  # `python -m` entry points run the CLI
        importlib.import_module(module.name)
print(" ".join(f"{name}=={importlib.metadata.version(name)}" for name in sys.argv[1:]))
"""


MINI_TRAIN = ["max_level=6", "train_paths_per_level=8", "val_paths_per_level=3", "num_envs=4",
              "chunk_iterations=8", "total_timesteps=128", "buffer_size=256",
              "learning_starts=20", "batch_size=8", "target_update_interval=64",
              "burn_in_episodes=4", "episodes_per_level=4", "eval_interval_episodes=6"]
"""`wayfinder train --set`s for one chunk on `mini` (4 envs x 8 iterations x train_freq 4)."""
MINI_PATHS = ("from wayfinder_jax import make_paths; import sys; make_paths('mini', 'all', 2, "
              "levels=range(2, 7), show_progress=False).save(sys.argv[1])")
LOAD_POLICY = ("from wayfinder_jax import load_policy; import sys; "
               "print([type(load_policy(p or None)).__name__ for p in sys.argv[1:]])")


def product_steps(venv: Path, tmp: Path) -> list[tuple[str, list[str]]]:
    """The product as a user runs it: the demo, a one-chunk train, its eval, load_policy."""
    wayfinder, python = str(venv / "bin" / "wayfinder"), str(venv / "bin" / "python")
    train, paths = tmp / "train", tmp / "mini-paths.npz"
    return [("wayfinder demo", [wayfinder, "demo", "--out", str(tmp / "demo")]),
            ("one-chunk train", [wayfinder, "train", "--map", "mini", "--out", str(train),
                                 "--quiet", *[a for kv in MINI_TRAIN for a in ("--set", kv)]]),
            ("mini paths", [python, "-c", MINI_PATHS, str(paths)]),
            ("eval of the trained policy", [
                wayfinder, "eval", "--map", "mini", "--paths", str(paths), "--limit", "5",
                "--high-level", "planner", "--policy", str(train / "policy.msgpack"),
                "--out", str(tmp / "eval"), "--no-figures", "--no-report", "--quiet"]),
            ("load_policy", [python, "-c", LOAD_POLICY, "", str(train / "policy.msgpack")])]


def norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def declared_floors(pyproject: Path = REPO / "pyproject.toml") -> dict[str, str]:
    """{name: lower bound} over the dependencies and every extra but `test`."""
    project = tomllib.loads(pyproject.read_text())["project"]
    extras = [reqs for extra, reqs in project["optional-dependencies"].items() if extra != "test"]
    floors: dict[str, str] = {}
    for req in [r for reqs in [project["dependencies"], *extras] for r in reqs]:
        if match := FLOOR.match(req):
            name, version = norm(match[1]), match[2]
            if name in floors and floors[name] != version:
                raise SystemExit(f"{name}: two floors in pyproject.toml, {floors[name]} "
                                 f"and {version}")
            floors[name] = version
    return floors


def run(cmd: list[str], what: str, **kw) -> tuple[bool, str, float]:
    """Runs `cmd`; returns (ok, output, seconds) and says what failed on stderr."""
    start = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, **kw)
    seconds = time.perf_counter() - start
    out = done.stdout + done.stderr
    if done.returncode:
        tail = "\n".join(out.strip().splitlines()[-15:])
        print(f"version floor: {what} failed (exit {done.returncode}):\n{tail}", file=sys.stderr)
    return done.returncode == 0, out, seconds


def junit_counts(path: Path) -> dict[str, int]:
    counts = {"passed": 0, "failed": 0, "skipped": 0}
    if not path.is_file():
        return counts
    for case in ET.parse(path).iter("testcase"):
        tags = {child.tag for child in case}
        kind = "failed" if tags & {"failure", "error"} else (
            "skipped" if "skipped" in tags else "passed")
        counts[kind] += 1
    return counts


def collected_here(tests: list[str]) -> int:
    ok, out, _ = run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                      "-p", "no:cacheprovider", *tests], "collecting here", cwd=REPO)
    return sum("::" in line for line in out.splitlines()) if ok else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--pin", action="append", default=[], metavar="NAME==VERSION")
    ap.add_argument("--torch", default=None, help="torch requirement (default: this build)")
    ap.add_argument("--venv", type=Path, help="build or reuse the venv here and keep it")
    args = ap.parse_args()
    pins = declared_floors()
    for pin in args.pin:
        name, _, version = pin.partition("==")
        pins[norm(name)] = version
    torch = args.torch
    if torch is None:
        try:
            torch = f"torch=={importlib.metadata.version('torch')}"
        except importlib.metadata.PackageNotFoundError:
            torch = ""
    if args.quick:
        torch = ""
    tests = QUICK_TESTS if args.quick else TESTS
    requirements = [f"{name}=={version}" for name, version in pins.items()]
    print(f"version floor: {' '.join(requirements)} {torch or '(no torch)'}", file=sys.stderr)

    with tempfile.TemporaryDirectory(prefix="wayfinder-floor-") as tmp:
        venv = args.venv or Path(tmp) / "venv"
        python, phases = venv / "bin" / "python", {}
        ok = python.exists() or run([sys.executable, "-m", "venv", str(venv)], "venv")[0]
        pip = [str(python), "-m", "pip", "install", "-q"]
        steps = [("install floors", [*pip, *requirements, "pytest", *([torch] if torch else [])]),
                 ("install checkout", [*pip, "--no-deps", "-e", str(REPO)]),
                 ("import every module", [str(python), "-c", IMPORT_CHECK, *pins]),
                 ("wayfinder --help", [str(venv / "bin" / "wayfinder"), "--help"])]
        if not args.quick:
            steps += product_steps(venv, Path(tmp))
        env = {**os.environ, "WAYFINDER_CACHE": str(Path(tmp) / "cache")}
        for what, cmd in steps:
            if ok:
                ok, out, phases[what] = run(cmd, what, cwd=tmp, env=env)
                if ok and what == "import every module":
                    print(f"version floor: in the venv {out.strip().splitlines()[-1]}",
                          file=sys.stderr)
        counts = {"passed": 0, "failed": 0, "skipped": 0}
        if ok:
            junit = Path(tmp) / "junit.xml"
            passed, out, phases["tests"] = run([str(python), "-m", "pytest", "-q", "-p",
                                                "no:cacheprovider", f"--junitxml={junit}",
                                                *tests], "tests", cwd=REPO)
            counts = junit_counts(junit)
            if passed:  # a failure's tail is already out
                print(out.strip().splitlines()[-1], file=sys.stderr)
    baseline = collected_here(tests)
    print(f"version floor: {counts['passed']} passed, {counts['failed']} failed, "
          f"{counts['skipped']} skipped of {baseline} collected here ({' '.join(tests)}); "
          + ", ".join(f"{what} {s:.0f} s" for what, s in phases.items()), file=sys.stderr)
    print(json.dumps({"metric": "floor_tests_passed", "value": counts["passed"],
                      "unit": "tests", "baseline": baseline,
                      "ratio": round(counts["passed"] / baseline, 3) if baseline else 0.0,
                      "product": ok and not args.quick}))
    return 0 if ok and counts["failed"] == 0 and counts["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
