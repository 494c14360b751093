"""The import rules between the layers (docs/design.md §2), read from the sources with ``ast``.

- ``master/`` imports neither ``models/`` nor ``fmus/``: it knows the project's units only through the entry points
  of pyproject.toml (unit kinds, report figures, commands, the FMUs' linux64 binary);
- ``fmus/`` does not import ``master/``;
- ``models/`` imports neither ``master/`` nor ``fmus/`` nor an FMI library, and names ``rebcosim`` only by relative
  imports, so it bundles into an FMU under a package name of its own;
- what an FMU bundles (``fmus.build.bundled_files``) imports, of rebcosim, only what the same FMU bundles.

Every ``import``, ``from … import`` (relative ones resolved against the file's package) and
``importlib.import_module("…")`` / ``__import__("…")`` with a literal name counts, at any depth of the file.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYERS = ("master", "fmus", "models")
FORBIDDEN = {
    "master": ("rebcosim.models", "rebcosim.fmus"),
    "fmus": ("rebcosim.master",),
    "models": ("rebcosim.master", "rebcosim.fmus", "fmpy", "pythonfmu"),
}


def _package(path: pathlib.Path) -> str:
    parts = ["rebcosim", *path.relative_to(ROOT).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts[:-1])


def imports(path: pathlib.Path, package: str | None = None) -> list[tuple[int, str, bool]]:
    """(line, absolute module name, written as an absolute ``rebcosim`` import) of every import in ``path``, in line
    order; relative imports are resolved against ``package`` (default: the file's own in the repository)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = package or _package(path)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name, alias.name.startswith("rebcosim")) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
                names = [module] if node.module else [f"{module}.{alias.name}" for alias in node.names]
                found += [(node.lineno, name, False) for name in names]
            else:
                found.append((node.lineno, node.module, node.module.startswith("rebcosim")))
                found += [
                    (node.lineno, f"{node.module}.{a.name}", False) for a in node.names if node.module == "rebcosim"
                ]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            if name in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                found.append((node.lineno, node.args[0].value, True))
    return sorted(found, key=lambda item: item[0])


def _files(layer: str) -> list[pathlib.Path]:
    return sorted((ROOT / layer).rglob("*.py"))


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


@pytest.mark.parametrize("layer", LAYERS)
def test_a_layer_imports_only_what_it_may(layer):
    bad = [
        f"{path.relative_to(ROOT)}:{line}: {module}"
        for path in _files(layer)
        for line, module, _ in imports(path)
        if any(_under(module, prefix) for prefix in FORBIDDEN[layer])
    ]
    assert not bad, f"{layer}/ imports what it must not:\n" + "\n".join(bad)


def test_models_name_rebcosim_only_by_relative_imports():
    bad = [
        f"{path.relative_to(ROOT)}:{line}: {module}"
        for path in _files("models")
        for line, module, absolute in imports(path)
        if absolute
    ]
    assert not bad, "models/ must bundle into an FMU under another package name:\n" + "\n".join(bad)


@pytest.mark.parametrize("kind", ["peec", "sph"])
def test_an_fmu_bundle_imports_only_itself(kind):
    from rebcosim.fmus.build import bundled_files

    files = bundled_files(kind)
    inside = {"rebcosim." + rel.removesuffix(".py").removesuffix("/__init__").replace("/", ".") for rel in files}
    inside.add("rebcosim")
    bad = []
    for rel, path in files.items():
        for line, module, absolute in imports(path):
            if absolute or (
                _under(module, "rebcosim") and module not in inside and module.rpartition(".")[0] not in inside
            ):
                bad.append(f"{rel}:{line}: {module}")
    assert not bad, f"the {kind} FMU's bundle imports what it does not hold:\n" + "\n".join(bad)


def test_the_reader_finds_each_kind_of_import(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from ..models.common import grid\n"
        "import rebcosim.fmus.build\n"
        "def f():\n"
        "    from . import units\n"
        "    importlib.import_module('rebcosim.fmus.x')\n"
    )
    found = [(module, absolute) for _, module, absolute in imports(probe, package="rebcosim.master")]
    assert found == [
        ("rebcosim.models.common", False),
        ("rebcosim.fmus.build", True),
        ("rebcosim.master.units", False),
        ("rebcosim.fmus.x", True),
    ]
