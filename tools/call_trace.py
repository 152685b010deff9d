"""How often one command moves between the product's modules (a measure of its architecture).

``python -m qada_gtsam.tools.call_trace`` runs ``qada track --mode smooth`` on the demo's office
log twice in one process: once to import everything, then under :func:`sys.setprofile`. Every
Python call and return changes the *current module* (the file of the innermost frame that is
product code: ``qada_gtsam/``, ``factors/``, ``tools/``); frames of other packages (numpy, GTSAM,
typer) leave it where it was, so GTSAM calling back into a factor counts as a move into the
factor's module. The sequence of current modules, with repeats merged, is a list of *stays*:

- ``moves``: changes of the current module (stays - 1);
- ``returns``: moves into a module already left earlier in the run;
- ``modules``: distinct product modules entered;
- ``distinct_moves``: distinct (from, to) module pairs among the moves, every loop counted once.

Loops count once per pass: a smoother iteration that calls into three modules per epoch adds six
moves per epoch (``distinct_moves`` counts each pair once). The counts are deterministic for a
given code and log (no clock decides a path in ``--mode smooth``), so two versions of the code
can be compared on the same files.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from collections import Counter
from pathlib import Path


def product_roots() -> dict[Path, str]:
    """Folders of product code, each with the prefix its modules are named by."""
    import qada_gtsam
    import qada_gtsam.factors
    import qada_gtsam.tools

    return {Path(module.__file__).resolve().parent: prefix for module, prefix in
            ((qada_gtsam.factors, "factors"), (qada_gtsam.tools, "tools"), (qada_gtsam, "qada_gtsam"))}


class ModuleTrace:
    """A profile function recording the sequence of current product modules."""

    def __init__(self, roots: dict[Path, str], exclude: str):
        self.roots = roots
        self.exclude = exclude
        self.names: dict[str, str | None] = {}
        self.stays: list[str] = []
        self.calls = 0

    def module(self, filename: str) -> str | None:
        name = self.names.get(filename, "")
        if name != "":
            return name
        name = None
        path = Path(filename).resolve()
        for root, prefix in self.roots.items():
            if path.is_relative_to(root) and path.suffix == ".py":
                name = f"{prefix}/{path.relative_to(root).as_posix()}"
                break
        if name == self.exclude:
            name = None
        self.names[filename] = name
        return name

    def enter(self, module: str) -> None:
        if not self.stays or self.stays[-1] != module:
            self.stays.append(module)

    def __call__(self, frame, event, arg) -> None:
        if event == "call":
            module = self.module(frame.f_code.co_filename)
            if module is not None:
                self.calls += 1
                self.enter(module)
        elif event == "return":
            caller = frame.f_back
            while caller is not None:
                module = self.module(caller.f_code.co_filename)
                if module is not None:
                    self.enter(module)
                    return
                caller = caller.f_back

    def summary(self, top: int = 15) -> dict:
        left: set[str] = set()
        returns = 0
        returns_to: Counter[str] = Counter()
        for previous, module in zip(self.stays, self.stays[1:], strict=False):
            left.add(previous)
            if module in left:
                returns += 1
                returns_to[module] += 1
        pairs = Counter(zip(self.stays, self.stays[1:], strict=False))
        return {"calls": self.calls, "stays": len(self.stays), "moves": max(len(self.stays) - 1, 0),
                "returns": returns, "modules": len(set(self.stays)), "distinct_moves": len(pairs),
                "returns_to": dict(returns_to.most_common(top)),
                "moves_between": {f"{a} -> {b}": count for (a, b), count in pairs.most_common(top)}}


def track_args(receiver: Path, output: Path) -> list[str]:
    """``qada track --mode smooth`` on the demo's office log (tools/demo.py, the Makefile)."""
    from qada_gtsam.scenarios.catalog import datasets_dir

    bags = datasets_dir() / "bags"
    return ["track", str(bags / "office_circle"), "--leds", str(bags / "office_circle.leds.yaml"),
            "--receiver", str(receiver), "--mode", "smooth", "-o", str(output), "--force"]


def run_quietly(args: list[str]) -> None:
    from qada_gtsam.tools.cli import main

    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
        main(args)


def trace_track(receiver: Path) -> dict:
    """The counts (module docstring) of one ``qada track --mode smooth`` on the office log."""
    with tempfile.TemporaryDirectory() as folder:
        args = track_args(receiver, Path(folder) / "office.tum")
        run_quietly(args)  # imports every module the command uses, outside the trace
        trace = ModuleTrace(product_roots(), exclude="tools/call_trace.py")
        sys.setprofile(trace)
        try:
            run_quietly(args)
        finally:
            sys.setprofile(None)
    return {"command": "qada " + " ".join(args), **trace.summary()}


def main() -> None:
    from qada_gtsam.scenarios.catalog import datasets_dir

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--receiver", type=Path, default=None,
                        help="receiver file (default: the demo's calibrated_receiver.yaml in "
                             "build/demo if it is there, else the office log's own)")
    parser.add_argument("--json", action="store_true", help="print every count as JSON")
    options = parser.parse_args()
    receiver = options.receiver
    if receiver is None:
        demo = Path("build/demo/calibrated_receiver.yaml")
        receiver = demo if demo.exists() else datasets_dir() / "bags" / "office_circle.receiver.yaml"
    result = trace_track(receiver)
    if options.json:
        print(json.dumps(result, indent=2))
        return
    print(result["command"])
    print(f"product calls {result['calls']}, moves between modules {result['moves']}, "
          f"returns to a module already left {result['returns']}, modules {result['modules']}, "
          f"distinct moves {result['distinct_moves']}")
    print("most returns to:", ", ".join(f"{k} {v}" for k, v in result["returns_to"].items()))


if __name__ == "__main__":
    main()
