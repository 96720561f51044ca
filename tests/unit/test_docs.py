"""The documents say what the tree holds and speak of the project only.

The README's layout block is checked against the tree both ways: every path it names exists,
every top-level folder and every package folder of src/surgact is named, and every module of a
package is named on that package's entry. So a module or folder added, moved or removed without
its README line fails here.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from factories import REPO

PACKAGE = REPO / "src" / "surgact"
README = REPO / "README.md"

# Folders that runs, tools and environments create at the top level; never part of the layout.
GENERATED = {"outputs", "multirun", "lightning_logs", "reports", "exported", "build", "dist"}

# Development rounds, roles and helpers have no place in project files ...
FORBIDDEN = re.compile(r"\bsessions?\b|\bthe lead\b|\bhelpers?\b", re.IGNORECASE)
# ... though in code a "helper" is a function: prose (Markdown, YAML comments) only.
PROSE_ONLY = re.compile(r"\bhelpers?\b", re.IGNORECASE)
# ... but ONNX Runtime's sessions are a technical term: allowed exactly in these forms.
ONNX_SESSION = re.compile(
    r"(?:ONNX Runtime|ONNX|ORT|static-shape) sessions?\b"  # prose: "ONNX Runtime session(s)"
    r"|\.session\b"  # an attribute: runner.session
    r"|\bsession(?=\.[a-z_]+)"  # its methods and option keys: session.io_binding()
    r"|\bsession(?:, \w+)? = "  # a local variable: session = self.session
    r"|\bsession option\b"
)
ISSUE_NUMBER = re.compile(r"\bissues? #?\d+", re.IGNORECASE)


def layout_entries(readme: Path = README) -> dict[str, str]:
    """The README's layout block as {path: its description, continuation lines included}."""
    text = readme.read_text(encoding="utf-8")
    section = text.split("\n## Layout\n", 1)[1]
    block = section.split("```\n", 2)[1]
    entries: dict[str, str] = {}
    current = None
    for line in block.splitlines():
        if not line.strip():
            continue
        if line[0].isspace():  # continuation of the entry above
            assert current is not None, f"README layout: {line.strip()!r} continues no entry"
            entries[current] += " " + line.strip()
            continue
        path, _, description = line.partition(" ")
        current = path.rstrip("/")
        entries[current] = description.strip()
    return entries


def top_level_folders() -> set[str]:
    """Top-level folders holding tracked files (outside git: every folder not generated)."""
    try:
        tracked = subprocess.run(
            ["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        tracked = []
    if tracked:
        return {p.split("/", 1)[0] for p in tracked if "/" in p}
    return {
        p.name
        for p in REPO.iterdir()
        if p.is_dir()
        and p.name not in GENERATED
        and not p.name.endswith(".egg-info")
        and (not p.name.startswith(".") or p.name == ".ci")
    }


def package_folders() -> list[Path]:
    return [PACKAGE] + sorted(
        p for p in PACKAGE.rglob("*") if p.is_dir() and p.name != "__pycache__"
    )


def test_every_path_the_layout_names_exists():
    missing = [path for path in layout_entries() if not (REPO / path).exists()]
    assert not missing, f"README layout names paths that do not exist: {missing}"


def test_the_layout_names_every_top_level_folder():
    named = set(layout_entries())
    # a folder is named by its own line or by a line for a folder inside it (src/surgact/)
    named |= {path.split("/", 1)[0] for path in named}
    missing = sorted(folder for folder in top_level_folders() if folder not in named)
    assert not missing, f"README layout misses top-level folders: {missing}"


def test_the_layout_names_every_package_and_its_modules():
    entries = layout_entries()
    problems = []
    for folder in package_folders():
        key = folder.relative_to(REPO).as_posix()
        if key not in entries:
            problems.append(f"{key}/ has no line")
            continue
        words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", entries[key]))
        modules = sorted(p.stem for p in folder.glob("*.py") if p.stem != "__init__")
        problems += [f"{key}/{m}.py is not named" for m in modules if m not in words]
    assert not problems, "README layout out of date: " + "; ".join(problems)


def test_the_layout_check_catches_drift(tmp_path):
    """The parser reads entries and continuation lines, so a dropped module is noticed."""
    readme = tmp_path / "README.md"
    readme.write_text(
        "# x\n\n## Layout\n\n```\nsrc/surgact/metrics/   segmental, trajectory,\n"
        "                       transitions\ntests/  pytest\n```\n",
        encoding="utf-8",
    )
    entries = layout_entries(readme)
    assert entries["src/surgact/metrics"] == "segmental, trajectory, transitions"
    assert entries["tests"] == "pytest"
    words = set(re.findall(r"[A-Za-z_]+", entries["src/surgact/metrics"]))
    assert "context" not in words  # metrics/context.py would be reported as not named


def project_files() -> list[Path]:
    """README.md, docs/ (without docs/archive/), conf/ and src/: the files that speak of today."""
    archive = REPO / "docs" / "archive"
    files = [README]
    for folder in ("docs", "conf", "src"):
        for path in sorted((REPO / folder).rglob("*")):
            if path.is_file() and path.suffix in {".md", ".py", ".yaml", ".yml", ".json", ".txt"}:
                if archive not in path.parents:
                    files.append(path)
    return files


def forbidden_words(text: str, code: bool = False) -> list[str]:
    """Each line with a forbidden word that is not one of ONNX Runtime's session forms."""
    hits = []
    for line in text.splitlines():
        allowed = [m.span() for m in ONNX_SESSION.finditer(line)]
        if code:
            allowed += [m.span() for m in PROSE_ONLY.finditer(line)]
        for match in FORBIDDEN.finditer(line):
            if not any(a <= match.start() < b for a, b in allowed):
                hits.append(line.strip())
                break
        else:
            if ISSUE_NUMBER.search(line):
                hits.append(line.strip())
    return hits


def test_project_files_speak_of_the_project_only():
    problems = []
    for path in project_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for line in forbidden_words(text, code=path.suffix == ".py"):
            problems.append(f"{path.relative_to(REPO)}: {line[:100]}")
    assert not problems, "rounds, roles, helpers or issue numbers:\n" + "\n".join(problems)


def test_the_word_check_allows_onnx_sessions_only():
    assert forbidden_words("ONNX Runtime sessions use one intra-op thread") == []
    assert forbidden_words("binding = self.session.io_binding()") == []
    assert forbidden_words("session = self.session") == []
    assert forbidden_words("def compose_helper():  # one helper", code=True) == []
    assert forbidden_words("measured in session 5", code=True)
    for text in (
        "measured in session 5",
        "the session's defaults",
        "the lead decides",
        "a helper for notebooks",
        "see issue 12",
        "ONNX Runtime sessions; in session 4 we measured",
    ):
        assert forbidden_words(text), text
