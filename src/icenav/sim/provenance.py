"""What made a simulated dataset, so a cached one can be told from a fresh one.

A dataset simulated by older simulator code, by another version of the libraries that render it, or
from another configuration is not the dataset the current code would make; a benchmark that reuses it
measures data nobody can make again, and figures measured on two folders compare only when both are
what one configuration makes now.  (How much the world matters: the 600 m rectangle's sonar reads
x / y 0.262 / 0.101 % on the fusion benchmarks' world and 0.359 / 0.219 % on the world of the same
scenario with its camera left out of the config, whose anomalies sit elsewhere; and 9534b59 reported
the 600 m surge's sonar y at 0.289 % on a cached camera-less folder, where the same commit reads
0.197 % on a freshly simulated one; 2026-12-25.)
``truth/provenance.yaml`` records the simulator's code
fingerprint (every icenav module the simulator imports, followed statically; their syntax trees, so
comments and docstrings do not count), the icenav and library
versions, and ``out_of_date`` compares a folder against what would be made now.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
from functools import lru_cache
from pathlib import Path

from ..io.files import read_yaml

PROVENANCE = "provenance.yaml"  # in the dataset's truth/
#: modules left out of the fingerprint: the package's own ``__init__``; the configuration models,
#: which hold every other stage's settings too (a simulation's settings are compared value by value,
#: ``truth/simulation.yaml`` against the config asked for); and this module, which records what made a
#: dataset and renders nothing (until 2026-12-25 it counted, and a refactoring of it made every cached
#: dataset stale)
NOT_FINGERPRINTED = ("icenav", "icenav.config", "icenav.sim.provenance")
#: libraries whose numerics the rendered bytes depend on
LIBRARIES = ("numpy", "opencv-contrib-python-headless", "scipy", "numba")


def _module_file(name: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    return Path(spec.origin) if spec is not None and spec.origin and spec.origin.endswith(".py") else None


def _imports(name: str, path: Path) -> set[str]:
    """The icenav modules ``name`` (at ``path``) imports, absolute or relative, with their packages."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "icenav")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "icenav":
                continue
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # a submodule, when it is one
    parents = {".".join(m.split(".")[:k]) for m in out for k in range(1, m.count(".") + 1)}
    return out | parents


@lru_cache(maxsize=None)
def simulator_sources() -> tuple[tuple[str, Path], ...]:
    """(module name, file) of every icenav module the simulator's mission module imports, directly or
    through others, sorted by name."""
    todo, seen = ["icenav.sim.mission"], {}
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _module_file(name)
        if path is None or name in NOT_FINGERPRINTED:  # an attribute imported from a module, not a module
            continue
        seen[name] = path
        todo.extend(_imports(name, path) - set(seen))
    return tuple(sorted(seen.items()))


def code_of(path: Path) -> str:
    """A module's code without its comments, docstrings and layout (its syntax tree, docstrings
    dropped): what runs, so editing the documentation does not make every dataset stale."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def simulator_fingerprint() -> str:
    """sha256 over the simulator's code (``simulator_sources``: names and ``code_of``; the syntax tree's
    form is Python's, so another Python version may read as changed code)."""
    h = hashlib.sha256()
    for name, path in simulator_sources():
        h.update(name.encode() + b"\0" + code_of(path).encode() + b"\0")
    return h.hexdigest()


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "missing"


def library_versions() -> dict[str, str]:
    return {lib: _version(lib) for lib in LIBRARIES}


def sensor_ids(config) -> list[str]:
    """Every sensor id a SimulationConfig (or its ``model_dump(mode="json")``) renders: the cameras',
    then the sonar's when enabled."""
    c = config if isinstance(config, dict) else config.model_dump(mode="json")
    return [cam["id"] for cam in c.get("cameras", [])] + ([c["sonar"]["id"]] if c.get("sonar", {}).get("enabled") else [])


def provenance(sensors: list[str] | None = None) -> dict:
    """What ``truth/provenance.yaml`` holds for a dataset simulated now, of ``sensors`` (the ids
    rendered; None: not recorded)."""
    return {"icenav": _version("icenav"), "sensors": None if sensors is None else list(sensors), "simulator_sha256": simulator_fingerprint(),
            "simulator_modules": [name for name, _ in simulator_sources()], "libraries": library_versions()}


def out_of_date(dataset: str | Path, config, sensors: list[str] | None = None) -> str | None:
    """Why the dataset folder is not what simulating ``config`` (a SimulationConfig, or its
    ``model_dump(mode="json")``) would make now, rendering ``sensors`` (ids; None: every sensor the
    config has), or None when it is: "no dataset", "simulated before its provenance was recorded",
    "simulation config changed: <keys>", "sensors rendered: <old> -> <new>", "simulator code changed",
    "libraries changed: <name old -> new>"."""
    d = Path(dataset)
    if not (d / "dataset.yaml").is_file():
        return "no dataset"
    prov_file, cfg_file = d / "truth" / PROVENANCE, d / "truth" / "simulation.yaml"
    if not prov_file.is_file() or not cfg_file.is_file():
        return "simulated before its provenance was recorded"
    stored = read_yaml(cfg_file)
    wanted = config if isinstance(config, dict) else config.model_dump(mode="json")
    changed = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
    if changed:
        return "simulation config changed: " + ", ".join(changed)
    prov, now = read_yaml(prov_file), provenance()
    rendered, asked = prov.get("sensors"), sensor_ids(wanted) if sensors is None else list(sensors)
    if rendered is not None and sorted(rendered) != sorted(asked):
        return f"sensors rendered: {', '.join(sorted(rendered))} -> {', '.join(sorted(asked))}"
    if prov.get("simulator_sha256") != now["simulator_sha256"]:
        return "simulator code changed"
    libs = [f"{k} {prov.get('libraries', {}).get(k)} -> {v}" for k, v in now["libraries"].items()
            if prov.get("libraries", {}).get(k) != v]
    if libs:
        return "libraries changed: " + ", ".join(libs)
    return None


def describe(dataset: str | Path) -> str | None:
    """One line on what simulated the dataset, and whether this installation would make the same
    (its own recorded config simulated now); None for a dataset that was not simulated."""
    d = Path(dataset) / "truth"
    if not (d / "simulation.yaml").is_file():
        return None
    if not (d / PROVENANCE).is_file():
        return "simulated before datasets recorded their provenance (truth/provenance.yaml)"
    prov = read_yaml(d / PROVENANCE)
    libs = ", ".join(f"{k} {v}" for k, v in prov.get("libraries", {}).items())
    why = out_of_date(dataset, read_yaml(d / "simulation.yaml"))
    return (f"icenav {prov.get('icenav')}, simulator {str(prov.get('simulator_sha256'))[:12]}, {libs}: "
            + ("what this installation simulates" if why is None else f"not what this installation simulates ({why})"))
