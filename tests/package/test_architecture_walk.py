"""The walk of one `wayfinder eval` call (issue 41): docs/architecture.md's "file by file"
section follows it, and the code keeps it straight.

The WALK of a command is every call of a `wayfinder_jax` function that receives the
command's options as an argument (by identity: the `EvalOptions`, its `.wayfinder`
`WayFinderConfig`, or a `LoopStatics` that config derived), in the order the calls start,
leaving out calls made while JAX traces (the device loop's jitted functions and what they
call: any call with a JAX frame below it). Each stop is (module, function, caller's module),
the caller being the nearest `wayfinder_jax` frame below the call (None: from outside the
package). A stop ENTERS its module when the caller is in another module; it CLIMBS when
its module's floor (docs/architecture.md's table, `test_layers.floors_of`) is above its
caller's.

Print the walk of a command (each stop; `>` marks an entry, `^` a climb):

    python tests/package/test_architecture_walk.py eval --map blocks --high-level planner --limit 4
"""

from __future__ import annotations

import sys
import threading
from collections import Counter
from dataclasses import dataclass

import pytest
from test_layers import PACKAGE, floor_of_module

from wayfinder_jax.closedloop.rollout import LoopStatics
from wayfinder_jax.closedloop.settings import WayFinderConfig
from wayfinder_jax.experiments.eval_options import EvalOptions

_PACKAGE_DIR = str(PACKAGE) + "/"
_VARARGS, _VARKEYWORDS = 0x04, 0x08  # inspect.CO_VARARGS, CO_VARKEYWORDS
_TRACKED = (EvalOptions, WayFinderConfig, LoopStatics)


@dataclass(frozen=True)
class Stop:
    """One call on the walk: `module` (dotted) and `function` (qualified name) called, and
    the module of the nearest package frame below it (None: called from outside)."""

    module: str
    function: str
    caller: str | None

    @property
    def enters(self) -> bool:
        return self.caller != self.module

    @property
    def climbs(self) -> bool:
        return self.caller is not None and (floor_of_module(self.module)
                                            > floor_of_module(self.caller))


def _arguments(frame) -> list:
    """The values a frame's function received (positional, keyword, *args, **kwargs)."""
    code, local = frame.f_code, frame.f_locals
    named = code.co_argcount + code.co_kwonlyargcount
    values = [local.get(name) for name in code.co_varnames[:named]]
    extra = iter(code.co_varnames[named:])
    if code.co_flags & _VARARGS:
        values += list(local.get(next(extra), ()))
    if code.co_flags & _VARKEYWORDS:
        values += list(local.get(next(extra), {}).values())
    return values


def _in_package(frame) -> bool:
    return frame.f_code.co_filename.startswith(_PACKAGE_DIR)


def _traced(frame) -> bool:
    """Whether JAX is running this frame (a `jax` frame below it: tracing or a transform)."""
    frame = frame.f_back
    while frame is not None:
        name = frame.f_globals.get("__name__", "")
        if name == "jax" or name.startswith(("jax.", "jaxlib.")):
            return True
        frame = frame.f_back
    return False


def _caller(frame) -> str | None:
    frame = frame.f_back
    while frame is not None and not _in_package(frame):
        frame = frame.f_back
    return None if frame is None else frame.f_globals["__name__"]


class _Recorder:
    """The profile hook: every package call receiving one of `_TRACKED`'s types, with the
    objects it received (the command's are picked out afterwards, by identity)."""

    def __init__(self):
        self.calls: list[tuple[Stop, list]] = []
        self.options: EvalOptions | None = None
        self.statics: list[tuple[object, object]] = []  # (config, LoopStatics it derived)

    def __call__(self, frame, event, arg):
        if event not in ("call", "return") or not _in_package(frame):
            return
        code = frame.f_code
        if event == "return":
            if code is EvalOptions.from_args.__func__.__code__ and self.options is None:
                self.options = arg
            elif code is LoopStatics.of.__func__.__code__:
                self.statics.append((frame.f_locals["config"], arg))
            return
        received = [v for v in _arguments(frame) if isinstance(v, _TRACKED)]
        if received and not _traced(frame):
            stop = Stop(frame.f_globals["__name__"], code.co_qualname, _caller(frame))
            self.calls.append((stop, received))

    def walk(self) -> list[Stop]:
        """The stops that received the command's own options, config or loop statics."""
        if self.options is None:
            raise ValueError("the command made no EvalOptions (not an eval command?)")
        ours = [self.options, self.options.wayfinder]
        ours += [statics for config, statics in self.statics if config is self.options.wayfinder]
        return [stop for stop, received in self.calls
                if any(v is o for v in received for o in ours)]


def record_walk(argv: list[str]) -> tuple[list[Stop], int]:
    """The walk of `wayfinder ARGV` (run in this process) and the command's exit status."""
    from wayfinder_jax.cli import main

    recorder = _Recorder()
    threading.setprofile(recorder)
    sys.setprofile(recorder)
    try:
        status = main(argv)
    finally:
        sys.setprofile(None)
        threading.setprofile(None)
    return recorder.walk(), status


def entries(walk: list[Stop]) -> Counter:
    """Module -> how many times the walk enters it."""
    return Counter(stop.module for stop in walk if stop.enters)


def format_walk(walk: list[Stop]) -> str:
    """One line a stop: `>` an entry, `^` a climb, the floor, module, function, caller."""
    short = lambda m: "-" if m is None else m.removeprefix("wayfinder_jax.")
    return "\n".join(f"{'>' if s.enters else ' '}{'^' if s.climbs else ' '} "
                     f"{floor_of_module(s.module)} {short(s.module)}.{s.function}  "
                     f"(from {short(s.caller)})" for s in walk)


@pytest.fixture(scope="module")
def mini_walk(mini_grid, tmp_path_factory):
    """The walk of `wayfinder eval --map mini --high-level planner` on the 4 paths of
    `experiments.evaluation`'s docstring example (the same shapes: the session's compiled
    device loop serves both)."""
    from wayfinder_jax.paths.generate import make_paths

    out = tmp_path_factory.mktemp("walk")
    make_paths("mini", "all", 2, levels=(2, 3), show_progress=False).save(out / "paths.npz")
    walk, status = record_walk(
        ["eval", "--map", "mini", "--paths", str(out / "paths.npz"), "--split", "all",
         "--high-level", "planner", "--out", str(out / "run"), "--store",
         str(out / "low.jsonl"), "--quiet"])
    assert status == 0
    return walk


@pytest.mark.slow  # a profiled `wayfinder eval`: a closed loop compiled under the hook
def test_the_walk_enters_each_module_at_most_twice(mini_walk):
    assert {m: n for m, n in entries(mini_walk).items() if n > 2} == {}


@pytest.mark.slow  # a profiled `wayfinder eval`: a closed loop compiled under the hook
def test_the_walk_never_climbs(mini_walk):
    assert [s for s in mini_walk if s.climbs] == []


@pytest.mark.slow  # a profiled `wayfinder eval`: a closed loop compiled under the hook
def test_the_walk_starts_in_the_cli_and_runs_the_evaluation(mini_walk):
    """Real stops, in order: the options checked, then `run_eval` from the CLI, which the
    device loop's host half is reached from."""
    functions = [(s.module.removeprefix("wayfinder_jax."), s.function) for s in mini_walk]
    assert functions.index(("experiments.eval_options", "EvalOptions.check")) < functions.index(
        ("experiments.evaluation", "run_eval")) < functions.index(
        ("closedloop.driver", "run_wayfinder"))
    assert Stop("wayfinder_jax.experiments.evaluation", "run_eval",
                "wayfinder_jax.cli.eval") in mini_walk


def test_a_hand_made_walk_is_counted():
    """Entries and climbs of a walk written by hand: base/ (floor 1) calling up into
    closedloop/ (6) climbs; a stop from outside the package enters and climbs nothing."""
    walk = [Stop("wayfinder_jax.cli.eval", "_eval", None),
            Stop("wayfinder_jax.closedloop.driver", "run_wayfinder", "wayfinder_jax.cli.eval"),
            Stop("wayfinder_jax.closedloop.driver", "_fly", "wayfinder_jax.closedloop.driver"),
            Stop("wayfinder_jax.closedloop.driver", "run_wayfinder", "wayfinder_jax.base.config")]
    assert entries(walk) == {"wayfinder_jax.cli.eval": 1, "wayfinder_jax.closedloop.driver": 2}
    assert [s.climbs for s in walk] == [False, False, False, True]


if __name__ == "__main__":
    stops, code = record_walk(sys.argv[1:])
    print(format_walk(stops))
    counts = entries(stops)
    print(f"{len(stops)} stops in {len({s.module for s in stops})} modules; "
          f"{sum(s.climbs for s in stops)} climbs; entered more than twice: "
          f"{ {m: n for m, n in counts.items() if n > 2} or 'none'}")
    sys.exit(code)
