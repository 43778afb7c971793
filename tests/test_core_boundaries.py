"""The layering of the code, checked on its source (shared/STYLE.md, issue 15).

* The core (bench/) reaches plugins only through entry points and their base classes: it
  imports no built-in plugin and writes none of their names; defaults, presets, comparisons
  and figures belong to the plugins (class attributes and hooks).
* bench/ is in wings that only import downward: the plugin-facing base modules, then
  ``bench.running``, ``bench.reporting``, ``bench.conformance`` (the shipped checks, which
  build plugins through the registry and draw plots), ``bench.cli``; there is no import cycle.
* A refiner reaches an NLP only through ``Problem.nlp(transcription)``; generators and
  refiners do not import each other.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

from tests.conftest import REPO

PLUGIN_PACKAGES = {"problems", "generators", "refiners"}
BUILTIN_NAMES = ("none", "ipopt", "sqp", "snopt", "uniform", "ddpm", "constrained", "knn",
                 "guided", "polished", "screened", "distilled", "tabletop", "twocar", "cartpole",
                 "quadrotor")
# Ordinary English words among them: banned as a whole string or quoted inside one, not as a
# word of a sentence ("uniform starts", "none registered").
ENGLISH_WORDS = {"none", "uniform", "constrained"}
# (file, string): the word, not the plugin. A manifest records "gpu": "none" when there is
# no GPU.
NOT_PLUGIN_NAMES = {("bench/provenance.py", "none")}

# The wings, lowest first; a module imports only from its own wing or a lower one.
WINGS = ["base", "bench.running", "bench.reporting", "bench.conformance", "bench.cli"]


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted((REPO / "bench").rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


MODULES = _modules()


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _imports(name: str, path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in the file, function-level ones included; ``from X
    import y`` counts as X.y where that is a module."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            for alias in node.names:
                child = f"{base}.{alias.name}"
                found.append((node.lineno, child if child in MODULES else base))
    return found


def _wing(module: str) -> int:
    if module == "bench.__main__":  # ``python -m bench`` is the command line
        return WINGS.index("bench.cli")
    for rank, wing in enumerate(WINGS[1:], 1):
        if module == wing or module.startswith(wing + "."):
            return rank
    return 0


def _graph() -> dict[str, set[str]]:
    return {name: {m for _, m in _imports(name, path) if m in MODULES}
            for name, path in MODULES.items()}


def test_core_never_imports_a_builtin_plugin():
    offenders = [f"{path.relative_to(REPO)}:{line} imports {module}"
                 for name, path in MODULES.items() for line, module in _imports(name, path)
                 if module.split(".")[0] in PLUGIN_PACKAGES]
    assert not offenders, offenders


def _strings_and_comments(path: Path) -> list[tuple[int, str, bool]]:
    """(line, text, is_comment) of every string constant and comment of a file."""
    out = [(node.lineno, node.value, False) for node in ast.walk(_tree(path))
           if isinstance(node, ast.Constant) and isinstance(node.value, str)]
    tokens = tokenize.generate_tokens(io.StringIO(path.read_text()).readline)
    out += [(t.start[0], t.string, True) for t in tokens if t.type == tokenize.COMMENT]
    return out


def _names_in(text: str, is_comment: bool) -> set[str]:
    found = set()
    for name in BUILTIN_NAMES:
        if name in ENGLISH_WORDS:
            quoted = re.search(rf"""['"`]{name}['"`.]""", text)
            if (text.strip() == name and not is_comment) or quoted:
                found.add(name)
        elif re.search(rf"(?<![\w-]){name}(?![\w-])", text):  # IPOPT (the solver) is not ipopt
            found.add(name)
    return found


def test_no_builtin_plugin_name_in_the_core():
    offenders = []
    for path in MODULES.values():
        relative = str(path.relative_to(REPO))
        for line, text, is_comment in _strings_and_comments(path):
            for name in sorted(_names_in(text, is_comment)):
                if (relative, name) not in NOT_PLUGIN_NAMES:
                    offenders.append(f"{relative}:{line} names '{name}': {text[:60]!r}")
    assert not offenders, "\n".join(offenders)


def test_the_name_check_has_teeth():
    assert _names_in("ipopt", False) == {"ipopt"}
    assert _names_in("e.g. ddpm.steps=50", False) == {"ddpm"}
    assert _names_in("none", False) == {"none"} and _names_in("'none'", True) == {"none"}
    assert _names_in("refiners (default: 'uniform')", False) == {"uniform"}
    assert not _names_in("IPOPT solves; uniform starts; none registered; two-car", False)


# Words of the core that some built-in plugin also uses as a setting name: each is the core's
# own concept here, not that plugin's setting.
CORE_WORDS = {
    "seed": "a seed (and, with epochs and device, what TrainableGenerator.TrainSettings has)",
    "epochs": "TrainableGenerator's contract: bench train --epochs",
    "device": "TrainableGenerator's contract: bench train --device",
    "start": "a shard's first row; a start's index",
    "starts": "uniform starts per instance (bench data --starts)",
    "data": "bytes to write; a plot's data",
    "base": "a variant's base name (NAME[LABEL])",
    "pool": "an executor",
    "tol": "the feasibility tolerance an argument is",
    "k_max": "attempts per instance (Table 3b)",
    "sampler": "a problem's parameter sampler (bench check's check)",
    "transcription": "Problem.nlp's argument (bench.nlp.Transcription)",
}


def _setting_names() -> set[str]:
    """Every setting name of a built-in plugin (sampling, solving, training and problem
    settings) that the core's own base settings do not declare."""
    import tomllib

    from bench.generator import GeneratorSettings
    from bench.ocp_settings import OCPSettings
    from bench.refiner import RefinerSettings
    from bench.registry import plugin_class

    core = (set(GeneratorSettings.model_fields) | set(RefinerSettings.model_fields)
            | set(OCPSettings.model_fields))
    groups = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"]
    names: set[str] = set()
    for group, kind in (("bench.generators", "generator"), ("bench.refiners", "refiner"),
                        ("bench.problems", "problem")):
        for name in groups[group]:
            cls = plugin_class(kind, name)
            names |= set(cls.Settings.model_fields)
            train = getattr(cls, "TrainSettings", None)
            names |= set(train.model_fields) if train is not None else set()
    return names - core


def _settings_in(text: str, names: set[str]) -> set[str]:
    """The setting names ``text`` uses as such: the whole string, quoted, or ``name=``."""
    return {name for name in names if text == name or re.search(
        rf"""['"`]{re.escape(name)}['"`]|(?<![\w.-]){re.escape(name)}=""", text)}


def test_no_setting_name_of_a_builtin_plugin_in_the_core():
    """A plugin's vocabulary is its own (issue 39): a command-line shortcut comes from the
    setting's own metadata (bench.settings.OPTION), a preset's margin from the refiner's
    margin_setting, a problem's tuning for a generator from Problem.tuned."""
    names = _setting_names() - set(CORE_WORDS)
    offenders = []
    for path in MODULES.values():
        for line, text, _ in _strings_and_comments(path):
            for name in sorted(_settings_in(text, names)):
                offenders.append(f"{path.relative_to(REPO)}:{line} names the setting "
                                 f"'{name}': {text[:60]!r}")
    assert not offenders, "\n".join(offenders)


def test_the_setting_check_has_teeth():
    names = {"backoff", "guidance_weight"}
    assert _settings_in("backoff", names) == {"backoff"}
    assert _settings_in("e.g. guidance_weight=2", names) == {"guidance_weight"}
    assert _settings_in("IPOPT's `backoff` setting", names) == {"backoff"}
    assert not _settings_in("solve with a backoff; ddpm.guidance_weight=2", names)
    assert {"backoff", "guidance_weight", "lambda_vio"} <= _setting_names()


def test_no_import_cycle_in_the_core():
    graph = _graph()
    state: dict[str, int] = {}  # 1: on the DFS stack, 2: done
    cycles: list[list[str]] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for child in sorted(graph[node]):
            if state.get(child) == 1:
                cycles.append(stack[stack.index(child):] + [child])
            elif child not in state:
                visit(child, stack + [child])
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, [" -> ".join(c) for c in cycles]


def test_wings_only_import_downward():
    offenders = []
    for name, path in MODULES.items():
        for line, module in _imports(name, path):
            if module not in MODULES or module == name:
                continue
            if _wing(module) > _wing(name):
                offenders.append(f"{name} ({WINGS[_wing(name)]}):{line} imports {module} "
                                 f"({WINGS[_wing(module)]})")
    assert not offenders, "\n".join(offenders)


def test_plugins_import_only_the_base_modules():
    """A plugin (the built-ins as much as a third party's) is written against the base
    modules, ``bench/*.py``: never the run machinery, the reporting or the CLI (issue 39)."""
    offenders = []
    for package in sorted(PLUGIN_PACKAGES):
        for path in _plugin_files(package):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            for line, module in _imports(name, path):
                if module.split(".")[0] == "bench" and _wing(module) > 0:
                    offenders.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    assert not offenders, "\n".join(offenders)


def test_every_wing_has_modules():
    for wing in WINGS[1:]:
        assert any(_wing(m) == WINGS.index(wing) and m != wing for m in MODULES), wing


# What a refiner asked of a problem before Problem.nlp answered it.
TRANSCRIPTION_PROBES = {"multiple_shooting", "symbolic", "lift", "project", "rollout_fn"}


def _plugin_files(package: str) -> list[Path]:
    return sorted((REPO / package).rglob("*.py"))


def test_refiners_reach_an_nlp_only_through_problem_nlp():
    offenders = []
    for path in _plugin_files("refiners"):
        for node in ast.walk(_tree(path)):
            where = f"{path.relative_to(REPO)}:{getattr(node, 'lineno', '?')}"
            if isinstance(node, ast.Attribute) and node.attr in ("multiple_shooting",
                                                                 "_multiple_shooting",
                                                                 "symbolic"):
                offenders.append(f"{where} calls .{node.attr}")
            if isinstance(node, ast.Name) and node.id in ("LiftedNLP", "OptimalControlProblem"):
                offenders.append(f"{where} uses {node.id}")
            if isinstance(node, ast.ImportFrom) and node.module == "bench.ocp":
                offenders.append(f"{where} imports bench.ocp")
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id in ("hasattr", "getattr")
                    and any(isinstance(a, ast.Constant) and a.value in TRANSCRIPTION_PROBES
                            for a in node.args)):
                offenders.append(f"{where} asks {node.func.id}(..., {node.args[1].value!r})")
    assert not offenders, "\n".join(offenders)


@pytest.mark.parametrize(("package", "other"), [("generators", "refiners"),
                                                ("refiners", "generators")])
def test_generators_and_refiners_do_not_import_each_other(package, other):
    offenders = []
    for path in _plugin_files(package):
        for node in ast.walk(_tree(path)):
            modules = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                       [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{path.relative_to(REPO)}:{node.lineno} imports {m}"
                          for m in modules if m.split(".")[0] == other]
    assert not offenders, offenders


def test_builtins_register_through_entry_points():
    import tomllib

    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    groups = pyproject["project"]["entry-points"]
    assert groups["bench.problems"] == {"tabletop": "problems.tabletop:Tabletop",
                                        "twocar": "problems.twocar:TwoCar",
                                        "cartpole": "problems.cartpole:CartPole",
                                        "quadrotor": "problems.quadrotor:Quadrotor"}
    registered = {name for group in groups.values() for name in group}
    assert registered == set(BUILTIN_NAMES)
    assert pyproject["project"]["scripts"]["bench"] == "bench.cli:main"


def test_the_defaults_the_core_uses_are_the_plugins_own_word():
    """bench run / solve / data defaults, Table 1's raw rows and the problem presets: each is
    a class attribute of a built-in plugin, found through the registry."""
    from bench.registry import create_problem, declaring, default_name, plugin_class
    from bench.running.config import run_refiners

    assert declaring("refiner", "identity", inherited=True) == ["none"]
    assert default_name("refiner", "--refiner") == "ipopt"
    assert default_name("generator", "--init") == "uniform"
    assert run_refiners(None) == ["none", "ipopt"]
    assert run_refiners(["sqp", "none", "sqp"]) == ["none", "sqp"]
    # a subclass of the default refiner does not inherit being the default
    ipopt = plugin_class("refiner", "ipopt")
    assert vars(type("Subclass", (ipopt,), {})).get("default", False) is False
    assert create_problem("twocar").presets["paper"]["max_final_time"] == 12.0
    assert create_problem("tabletop").final_time([3.5, 0.0]) == 3.5


def test_v_is_written_once():
    """V's hinge, max(0, g - r + margin) and max(0, |h| - r + margin), is bench.backend.
    hinge_terms alone (issue 39): numpy, torch and the CasADi graph the native kernel is
    generated from call it, so no module that evaluates V writes a max of its own."""
    evaluating = [REPO / "bench" / "problem.py", REPO / "bench" / "problem_casadi.py",
                  REPO / "generators" / "violation_gradient.py", REPO / "generators" / "polish.py"]
    offenders = []
    for path in evaluating:
        for node in ast.walk(_tree(path)):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ("relu", "maximum", "fmax", "clamp_min")):
                offenders.append(f"{path.relative_to(REPO)}:{node.lineno} calls "
                                 f".{node.func.attr}")
    assert not offenders, "\n".join(offenders)


def test_no_module_imports_another_modules_private_name():
    """A name one module takes from another is public (issue 39: split modules imported each
    other's underscore names)."""
    offenders = []
    for package in ["bench", *sorted(PLUGIN_PACKAGES)]:
        for path in sorted((REPO / package).rglob("*.py")):
            for node in ast.walk(_tree(path)):
                if isinstance(node, ast.ImportFrom) and node.module:
                    offenders += [f"{path.relative_to(REPO)}:{node.lineno} takes {alias.name} "
                                  f"from {node.module}" for alias in node.names
                                  if alias.name.startswith("_") and not alias.name.startswith("__")]
    assert not offenders, "\n".join(offenders)
