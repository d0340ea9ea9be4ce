"""The repository documents itself: no machine's paths or outside briefs named, links that resolve,
and every executable and `pbvs` command described in README.md or docs/design.md."""
import argparse
import re
import runpy
import shutil
import subprocess
from pathlib import Path

import pytest
import setuptools

from pbvs_ros.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "bags" / "README.md"]
# Built from pieces so that this file does not match its own patterns.
MACHINE_PATH = re.compile("|".join(re.escape("/" + part + "/") for part in ("work", "tmp", "root", "home")) + "|" + re.escape(".." + "/shared"))
OUTSIDE_BRIEFS = re.compile(r"\b(?:" + "|".join(name + r"\.md" for name in ("DESIGN", "BAGS", "STYLE")) + r")\b")
# [text](target) of Markdown, not images' or references' syntax variants: all this repo uses
LINK = re.compile(r"\[[^\]\n]*\]\(([^)\s]+)\)")


UNTRACKED_DIRS = {".git", ".venv", "build", "install", "log", ".pytest_cache", ".hypothesis", "__pycache__"}


def tracked_text_files() -> list[Path]:
    """The repository's text files: git's list in a checkout, else every file outside the build's folders."""
    if shutil.which("git") is not None and (ROOT / ".git").exists():
        names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout.split(b"\0")
        paths = [ROOT / name.decode() for name in filter(None, names)]
    else:
        paths = [p for p in ROOT.rglob("*") if not UNTRACKED_DIRS & set(p.relative_to(ROOT).parts) and ".egg-info" not in str(p)]
    files = []
    for path in paths:
        if not path.is_file():
            continue  # deleted in the work tree, not yet in the index
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue  # binary (the sample bag's .mcap)
        files.append(path)
    return files


def offending_lines(pattern: re.Pattern) -> list[str]:
    hits = []
    for path in tracked_text_files():
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()[:120]}")
    return hits


def test_no_tracked_file_names_an_absolute_path_of_a_machine():
    assert offending_lines(MACHINE_PATH) == []


def test_no_tracked_file_points_at_briefs_outside_the_repository():
    assert offending_lines(OUTSIDE_BRIEFS) == []


def test_the_patterns_catch_what_they_are_for():
    assert MACHINE_PATH.search("see " + "/" + "tmp/x") and MACHINE_PATH.search("../" + "shared/y")
    assert OUTSIDE_BRIEFS.search("as " + "BAGS" + ".md says") and not OUTSIDE_BRIEFS.search("docs/bags.md")


@pytest.mark.parametrize("document", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_points_at_a_file_that_exists(document: Path):
    missing = []
    for target in LINK.findall(document.read_text()):
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL or an anchor of the same page
        if not (document.parent / target.split("#")[0]).exists():
            missing.append(target)
    assert missing == []


def test_readme_links_the_design_bags_and_benchmarks_pages():
    links = set(LINK.findall((ROOT / "README.md").read_text()))
    assert {"docs/design.md", "docs/bags.md", "docs/benchmarks.md"} <= links


def console_scripts(monkeypatch) -> list[str]:
    """The console_scripts of setup.py, as setuptools would be given them."""
    given: dict = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kwargs: given.update(kwargs))
    monkeypatch.chdir(ROOT)
    runpy.run_path(str(ROOT / "setup.py"))
    return [entry.split("=")[0].strip() for entry in given["entry_points"]["console_scripts"]]


def pbvs_commands(parser: argparse.ArgumentParser, prefix: str = "pbvs") -> list[str]:
    """Every command line of the `pbvs` argparse tree: `pbvs bag`, `pbvs bag record`, ..."""
    found = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                found += [f"{prefix} {name}", *pbvs_commands(child, f"{prefix} {name}")]
    return found


def documentation() -> str:
    return (ROOT / "README.md").read_text() + (ROOT / "docs" / "design.md").read_text()


def test_every_executable_is_described(monkeypatch):
    scripts = console_scripts(monkeypatch)
    assert {"sim", "controller", "pbvs"} <= set(scripts)
    text = documentation()
    assert [name for name in scripts if f"`{name}`" not in text] == []


def test_every_pbvs_command_is_described():
    commands = pbvs_commands(build_parser())
    assert {"pbvs launch", "pbvs bag record", "pbvs bench laws"} <= set(commands)
    text = documentation()
    assert [command for command in commands if not re.search(re.escape(command) + r"\b", text)] == []


# --- docs/design.md's parameter lists are the nodes' declarations ----------------------------

TOKEN = re.compile(r"`([^`]+)`")


def design_parameter_lists() -> dict[str, str]:
    """node -> the text of its item in docs/design.md's "Parameters" section."""
    section = (ROOT / "docs" / "design.md").read_text().split("\n## Parameters\n", 1)[1].split("\n## ", 1)[0]
    items = {}
    for item in re.split(r"\n- ", "\n" + section.split("\n\n")[1])[1:]:  # the list: the section's second paragraph
        head, text = re.match(r"\*\*(\w+)\*\*(?: and \*\*\w+\*\*)?:(.*)", item, re.DOTALL).groups()
        if head == "recorder":  # one item for both: "Recorder: ... Player: ..."
            items["recorder"], items["player"] = re.search(r"Recorder:(.*)Player:(.*)", text, re.DOTALL).groups()
            continue
        items[head] = text
    return items


def named_parameters(text: str, declared: set[str]) -> set[str]:
    """The declared parameters a list names: `name`, `prefix.*`, or a short `fy` after `camera.fx`."""
    tokens = [t for t in TOKEN.findall(text) if "/" not in t and " " not in t and ":" not in t]
    named = set()
    for token in tokens:
        if token.endswith(".*"):
            found = {name for name in declared if name.startswith(token[:-1])}
        elif token in declared:
            found = {token}
        else:  # a sibling's short name: `fy` of `camera.fx`, `fy`, ...
            found = {name for name in declared if "." in name and name.rsplit(".", 1)[1] == token
                     and any(t.startswith(name.rsplit(".", 1)[0] + ".") for t in tokens)}
        assert found, f"`{token}` is not a parameter of the node: {sorted(declared)}"
        named |= found
    return named


def test_design_md_lists_every_parameter_of_every_node_and_only_those():
    from pbvs_ros.nodes._params_file import NODES, node_params

    items = design_parameter_lists()
    assert set(items) == set(NODES)
    for node in NODES:
        declared = {p.name for p in node_params(node)}
        assert named_parameters(items[node], declared) == declared, node


def test_design_md_says_which_parameters_are_read_only():
    from pbvs_ros.nodes._params_file import node_params

    read_only = {node: {p.name for p in node_params(node) if p.read_only} for node in design_parameter_lists()}
    every = {node: {p.name for p in node_params(node)} for node in read_only}
    assert read_only["sim"] == every["sim"] - {"lockstep_timeout", "command_timeout"}  # "All but ... read at start only"
    assert read_only["led_detector"] == {"image_qos"}  # "(`image_qos`, read at start)"
    assert read_only["pose_estimator"] == set()
    assert read_only["controller"] == set()  # "Every one can be set while the node runs"
    assert read_only["recorder"] == every["recorder"] and read_only["player"] == every["player"]  # "every parameter is read-only"


def test_design_md_topic_table_is_names_py():
    from pbvs_ros import names

    section = (ROOT / "docs" / "design.md").read_text().split("\n## Topics\n", 1)[1].split("\n## ", 1)[0]
    table = re.findall(r"^\| `(/[^`]+)` \| (\S+) \|", section, re.MULTILINE)
    topics = [value for key, value in vars(names).items() if key.isupper() and isinstance(value, str)
              and not value.startswith("~") and key != "ROOT"]
    assert sorted(topic for topic, _ in table) == sorted(names.resolve(topic) for topic in topics)
    services = re.findall(r"`(/\w+/\w+)`", section.split("Services,", 1)[1])
    private = {value for key, value in vars(names).items() if isinstance(value, str) and value.startswith("~/")}
    node_of = {"learn_reference": "controller", "counts": "recorder", "split": "recorder", "status": "recorder"}
    expected = {names.resolve(name, node=node_of.get(name[2:], "player")) for name in private}
    assert set(services) == expected


def test_design_md_layout_names_every_module_of_the_library():
    layout = (ROOT / "docs" / "design.md").read_text().split("## Layout of the package", 1)[1].split("\n## ", 1)[0]
    package = ROOT / "pbvs_ros"
    modules = [p for folder in ("", "perception", "control", "robot", "sim", "rosbag", "nodes")
               for p in sorted((package / folder).glob("*.py")) if p.name != "__init__.py"
               and not (folder == "nodes" and not p.name.startswith("_"))]  # the nodes: the executables' table
    assert len(modules) > 30
    assert [str(p.relative_to(package)) for p in modules if not re.search(rf"\b{re.escape(p.name)}\b", layout)] == []
