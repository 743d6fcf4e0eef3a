"""The launch files, checked statically (no `launch` on PyPI): every executable, package, included launch file
and parameters file they name exists, and every launch argument is declared with a description."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_DIR = ROOT / "launch_scripts"
LAUNCH_FILES = sorted(LAUNCH_DIR.glob("*.launch.py"))
PACKAGE = "bathy_lc_ros"
INSTALL_SHARE = ROOT / "install" / PACKAGE / "share" / PACKAGE
INSTALL_LIB = ROOT / "install" / PACKAGE / "lib" / PACKAGE


def console_scripts() -> set[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values):
                if isinstance(k, ast.Constant) and k.value == "console_scripts":
                    return {e.value.split("=")[0].strip() for e in v.elts}
    raise AssertionError("setup.py has no console_scripts")


def share_sources() -> dict[str, Path]:
    """share/<pkg>/<sub> → the source folder setup.py's data_files installs there (glob patterns)."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Tuple) and len(node.elts) == 2:
            dest, src = node.elts
            if isinstance(src, ast.Call) and getattr(src.func, "id", "") == "glob":
                pattern = src.args[0].value
                d = ast.unparse(dest)
                sub = d.split("/")[-1].strip("'\" ")
                out[sub] = (ROOT / pattern).parent
    return out


def calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == name]


def kw(call, key):
    for k in call.keywords:
        if k.arg == key:
            return k.value
    return None


def const(node):
    return node.value if isinstance(node, ast.Constant) else None


def path_joins(tree):
    """PathJoinSubstitution([FindPackageShare(pkg), 'a', 'b']) → (pkg, ['a', 'b'])."""
    out = []
    for c in calls(tree, "PathJoinSubstitution"):
        elts = c.args[0].elts
        head = elts[0]
        assert isinstance(head, ast.Call) and head.func.id == "FindPackageShare", ast.unparse(c)
        out.append((const(head.args[0]), [const(e) for e in elts[1:]]))
    return out


def declared_args(tree) -> dict[str, ast.Call]:
    return {const(c.args[0]): c for c in calls(tree, "DeclareLaunchArgument")}


@pytest.fixture(params=LAUNCH_FILES, ids=lambda p: p.name)
def launch(request):
    return request.param, ast.parse(request.param.read_text())


def test_the_two_launch_files_exist():
    assert {p.name for p in LAUNCH_FILES} >= {"pipeline.launch.py", "pipeline_with_bag.launch.py"}


def test_executables_and_packages_exist(launch):
    path, tree = launch
    scripts = console_scripts()
    for c in calls(tree, "Node"):
        pkg, exe = const(kw(c, "package")), const(kw(c, "executable"))
        assert pkg == PACKAGE, f"{path.name}: package {pkg!r}"
        assert exe in scripts, f"{path.name}: executable {exe!r} is not a console script of setup.py"
        assert (INSTALL_LIB / exe).is_file(), f"{INSTALL_LIB / exe} missing: run scripts/setup_env.sh"
        assert kw(c, "parameters") is not None, f"{path.name}: node {exe} gets no parameters"
    for c in calls(tree, "FindPackageShare"):
        assert const(c.args[0]) == PACKAGE
    assert f"<name>{PACKAGE}</name>" in (ROOT / "package.xml").read_text()


def test_every_named_file_is_installed_from_the_source_tree(launch):
    path, tree = launch
    sources = share_sources()
    for pkg, parts in path_joins(tree):
        assert pkg == PACKAGE and all(isinstance(p, str) for p in parts), (path.name, parts)
        sub, name = parts[0], parts[-1]
        assert sub in sources, f"{path.name}: share/{PACKAGE}/{sub} is not installed by setup.py"
        src = sources[sub] / name
        assert src.is_file(), f"{path.name}: {src} does not exist"
        assert (INSTALL_SHARE / sub / name).exists(), f"{INSTALL_SHARE / sub / name}: run scripts/setup_env.sh"
    assert any(parts[-1] == "default.yaml" for _, parts in path_joins(tree)), "the params file is not named"


def test_arguments_are_declared_with_descriptions_and_used(launch):
    path, tree = launch
    decl = declared_args(tree)
    assert decl, path.name
    for name, c in decl.items():
        d = kw(c, "description")
        text = ast.unparse(d) if d is not None else ""
        assert d is not None and len(text) > 10, f"{path.name}: argument {name!r} has no description"
    used = {const(c.args[0]) for c in calls(tree, "LaunchConfiguration")}
    assert used <= set(decl), f"{path.name}: undeclared {used - set(decl)}"
    assert set(decl) <= used, f"{path.name}: declared but unused {set(decl) - used}"


def test_includes_pass_declared_arguments():
    with_bag = ast.parse((LAUNCH_DIR / "pipeline_with_bag.launch.py").read_text())
    pipeline_args = set(declared_args(ast.parse((LAUNCH_DIR / "pipeline.launch.py").read_text())))
    includes = calls(with_bag, "IncludeLaunchDescription")
    assert len(includes) == 1
    la = kw(includes[0], "launch_arguments")
    keys = {const(k) for k in la.func.value.keys}
    assert keys <= pipeline_args and "use_sim_time" in keys
    values = {const(k): v for k, v in zip(la.func.value.keys, la.func.value.values)}
    assert const(values["use_sim_time"]) == "true"
    play = calls(with_bag, "ExecuteProcess")
    assert len(play) == 1
    cmd = [const(e) for e in kw(play[0], "cmd").elts]
    assert cmd[:4] == ["ros2", "bag", "play", "--clock"]


def test_launch_files_import_only_launch_packages_and_the_standard_library(launch):
    path, tree = launch
    for n in ast.walk(tree):
        if isinstance(n, ast.ImportFrom):
            assert n.module.split(".")[0] in {"launch", "launch_ros", "os", "tempfile"}, (path.name, n.module)
        elif isinstance(n, ast.Import):
            assert all(a.name in {"os", "tempfile"} for a in n.names), path.name
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
