"""The code's layout (issue 25; README, "How the code is organized"): layers that import downward
only, no private name imported from another module, and size limits on modules and folders.

Product code is ``qada_gtsam/``, ``factors/`` (``qada_gtsam.factors``) and ``tools/``
(``qada_gtsam.tools``). Imports are read with :mod:`ast` (those inside functions too), never
executed.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Folder of each installed package (pyproject.toml's package-dir).
PACKAGE_DIRS = {"qada_gtsam": ROOT / "qada_gtsam", "qada_gtsam.factors": ROOT / "factors",
                "qada_gtsam.tools": ROOT / "tools"}
#: The layers, bottom first; each holds units, each unit one or more packages or modules (its
#: first names it). A module may import from its own unit and from the units of lower layers; the
#: units of one layer do not import each other.
LAYERS: tuple[tuple[tuple[str, ...], ...], ...] = (
    (("qada_gtsam",),),  # the package's lazy exports (by name, no import)
    # the model: the measurement function and what it is a function of (the receiver's
    # parameters, the LED map and the receiver file)
    (("qada_gtsam.model", "qada_gtsam.intrinsics", "qada_gtsam.config"),),
    # observations: an epoch, a logged or simulated log, the IMU beside the receiver
    (("qada_gtsam.epoch", "qada_gtsam.epoch_table"),),
    (("qada_gtsam.rss_log",),),
    (("qada_gtsam.imu",), ("qada_gtsam.faults",), ("qada_gtsam.evaluation",),
     ("qada_gtsam.trajectory_metrics",)),
    (("qada_gtsam.simulation",), ("qada_gtsam.scenarios",)),
    (("qada_gtsam.simulated_logs",),),
    # GTSAM factors on the model
    (("qada_gtsam.factors",),),
    # the estimators' shared pieces, then the estimators by role
    (("qada_gtsam.assessment",), ("qada_gtsam.graphs",)),
    (("qada_gtsam.per_epoch",),),
    (("qada_gtsam.smoothing",), ("qada_gtsam.online",)),
    (("qada_gtsam.calibration",), ("qada_gtsam.inertial",)),
    (("qada_gtsam.bounds",), ("qada_gtsam.baselines",)),
    # the library side of the commands, the studies and benchmarks, the command line
    (("qada_gtsam.pipelines",),),
    (("qada_gtsam.experiments",),),
    (("qada_gtsam.benchmarks",),),
    (("qada_gtsam.tools",),),
)
#: The limits: lines of one module, and share of the product's lines in one folder of qada_gtsam/.
MAX_MODULE_LINES = 500
MAX_FOLDER_SHARE = 0.20


@cache
def product_modules() -> dict[str, Path]:
    """Dotted name -> file of every product module."""
    modules = {}
    for package, folder in PACKAGE_DIRS.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            if package == "qada_gtsam" and parts and parts[0] in ("factors", "tools"):
                continue
            modules[".".join([package, *parts])] = path
    return modules


def unit_of(module: str) -> str | None:
    """The unit (LAYERS) a module belongs to, by its name: the unit with the longest package or
    module that is the module or contains it."""
    matches = [(len(prefix), unit[0]) for layer in LAYERS for unit in layer for prefix in unit
               if module == prefix or module.startswith(prefix + ".")]
    return max(matches, default=(0, None))[1]


def layer_of(unit: str) -> int:
    return next(index for index, layer in enumerate(LAYERS)
                if any(members[0] == unit for members in layer))


def imports_of(path: Path) -> list[tuple[str, list[str], int]]:
    """(imported module, imported names, line) of every product import in a file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.startswith("qada_gtsam"):
                found.append((node.module, [alias.name for alias in node.names], node.lineno))
        elif isinstance(node, ast.Import):
            found += [(alias.name, [], node.lineno) for alias in node.names
                      if alias.name.startswith("qada_gtsam")]
    return found


def resolved(module: str, names: list[str]) -> list[tuple[str, str | None]]:
    """(module, name) pairs: ``from package import module`` names a module, not an attribute."""
    if not names:
        return [(module, None)]
    modules = product_modules()
    return [(f"{module}.{name}", None) if f"{module}.{name}" in modules else (module, name)
            for name in names]


def test_every_product_module_has_a_layer():
    unplaced = sorted(name for name in product_modules() if unit_of(name) is None)
    assert not unplaced, f"modules outside every layer of LAYERS: {unplaced}"


def test_imports_go_downward_only():
    """No import of a higher layer's unit, nor of another unit of the same layer."""
    wrong: set[str] = set()
    for module, path in sorted(product_modules().items()):
        source = unit_of(module)
        for imported, names, line in imports_of(path):
            for target, _ in resolved(imported, names):
                unit = unit_of(target)
                if unit is not None and unit != source and layer_of(unit) >= layer_of(source):
                    wrong.add(f"{path.relative_to(ROOT)}:{line} imports {target} "
                              f"({unit} is not below {source})")
    assert not wrong, "\n".join(sorted(wrong))


def test_no_private_name_is_imported_from_another_module():
    """A helper two modules share is public (in the lower of the two)."""
    wrong = []
    for path in sorted(product_modules().values()):
        for imported, names, line in imports_of(path):
            for target, name in resolved(imported, names):
                private_module = any(part.startswith("_") for part in target.split("."))
                if private_module or (name is not None and name.startswith("_")):
                    wrong.append(f"{path.relative_to(ROOT)}:{line} imports "
                                 f"{target}{'' if name is None else '.' + name}")
    assert not wrong, "\n".join(wrong)


def line_count(path: Path) -> int:
    return len(path.read_text().splitlines())


def test_no_module_is_longer_than_the_limit():
    long = {str(path.relative_to(ROOT)): line_count(path)
            for path in product_modules().values() if line_count(path) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


def test_no_folder_holds_more_than_its_share_of_the_product():
    """Each folder of qada_gtsam/, with its subfolders, and every folder's own files."""
    lines = {path: line_count(path) for path in product_modules().values()}
    total = sum(lines.values())
    shares = {}
    folders = {path.parent for path in lines} | {
        folder for folder in (ROOT / "qada_gtsam").rglob("*") if folder.is_dir()}
    for folder in folders:
        own = sum(count for path, count in lines.items() if path.parent == folder)
        shares[f"{folder.relative_to(ROOT)}/*.py"] = own / total
        if folder != ROOT / "qada_gtsam" and folder.is_relative_to(ROOT / "qada_gtsam"):
            within = sum(count for path, count in lines.items() if path.is_relative_to(folder))
            shares[f"{folder.relative_to(ROOT)}/**"] = within / total
    over = {name: round(share, 3) for name, share in shares.items() if share > MAX_FOLDER_SHARE}
    assert not over, f"folders over {MAX_FOLDER_SHARE:.0%} of {total} product lines: {over}"


def test_every_package_says_what_it_is_for_and_what_it_may_import():
    missing = []
    for module, path in product_modules().items():
        if path.name != "__init__.py" or module in ("qada_gtsam",):
            continue
        docstring = ast.get_docstring(ast.parse(path.read_text())) or ""
        if "import" not in docstring.lower():
            missing.append(str(path.relative_to(ROOT)))
    assert not missing, f"packages whose docstring does not say what they may import: {missing}"
