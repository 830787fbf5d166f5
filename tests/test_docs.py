"""The README and docs/*.md: size, links and anchors, paths, code blocks and commands that exist.

Each check is parametrised over the Markdown files, and a failure lists every offending
``file:line`` at once.
"""

from __future__ import annotations

import ast
import glob
import importlib
import itertools
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
FILES = [README, *DOCS]
IDS = [str(p.relative_to(ROOT)) for p in FILES]

README_MAX_BYTES = 12 * 1024
PROJECT_PACKAGES = ("groundstation", "sim_vehicle", "protocols")
PATH_PREFIXES = (
    "groundstation/",
    "sim_vehicle/",
    "protocols/",
    "tests/",
    "bench/",
    "scenarios/",
    "docs/",
    ".ci/",
)
SUBCOMMANDS = {
    p.stem.replace("_", "-")
    for p in (ROOT / "groundstation" / "commands").glob("*.py")
    if p.stem != "__init__"
}
SHELL_LANGS = {"sh", "shell", "bash", "console"}


@dataclass(frozen=True)
class Block:
    """A fenced code block: its info string, first content line (1-based) and text."""

    lang: str
    line: int
    text: str


@dataclass(frozen=True)
class Doc:
    path: Path
    lines: list[str]
    blocks: list[Block]
    #: The lines outside fenced blocks (fenced lines blanked, so line numbers stay true).
    prose: list[str]

    @property
    def name(self) -> str:
        return str(self.path.relative_to(ROOT))


_FENCE = re.compile(r"^\s{0,3}(`{3,}|~{3,})\s*([^`\s]*)")


def parse(path: Path) -> Doc:
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks: list[Block] = []
    prose: list[str] = []
    fence: str | None = None
    lang, start, body = "", 0, []
    for k, line in enumerate(lines, start=1):
        m = _FENCE.match(line)
        if fence is None:
            if m:
                fence, lang, start, body = m.group(1), m.group(2).lower(), k + 1, []
                prose.append("")
            else:
                prose.append(line)
        else:
            prose.append("")
            if m and m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence) and not m.group(2):
                blocks.append(Block(lang, start, "\n".join(body)))
                fence = None
            else:
                body.append(line)
    assert fence is None, f"{path}: unclosed code fence opened before line {start}"
    return Doc(path, lines, blocks, prose)


DOCS_PARSED = {p: parse(p) for p in FILES}


def github_anchor(heading: str) -> str:
    """GitHub's anchor of a heading: link text kept, lowercase, punctuation removed, spaces to
    hyphens (letters, digits, '-' and '_' are kept)."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip())
    text = text.lower()
    text = "".join(ch for ch in text if ch.isalnum() or ch in " -_")
    return text.replace(" ", "-")


def anchors(doc: Doc) -> set[str]:
    """Every heading's anchor, duplicates numbered as GitHub numbers them (-1, -2, ...)."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for line in doc.prose:
        m = re.match(r"^\s{0,3}#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base = github_anchor(m.group(1))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def prose_text(doc: Doc) -> str:
    return "\n".join(doc.prose)


def line_of(text: str, offset: int) -> int:
    return text.count("\n", 0, offset) + 1


def inline_code(doc: Doc) -> list[tuple[int, str]]:
    """(line, content) of every inline code span outside fenced blocks (spans may wrap lines)."""
    text = prose_text(doc)
    return [
        (line_of(text, m.start()), m.group(2).replace("\n", " "))
        for m in re.finditer(r"(`+)(.+?)\1", text, flags=re.S)
    ]


_LINK = re.compile(r"(!?)\[((?:[^\[\]]|\[[^\]]*\])*)\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def links(doc: Doc) -> list[tuple[int, str]]:
    """(line, target) of every Markdown link and image outside code (fenced or inline)."""
    text = prose_text(doc)
    # Blank inline code so `[x](y)` inside backticks is not a link; keep the offsets.
    text = re.sub(r"(`+)(.+?)\1", lambda m: " " * len(m.group(0)), text, flags=re.S)
    return [(line_of(text, m.start()), m.group(3)) for m in _LINK.finditer(text)]


def resolve_link(doc: Doc, target: str) -> str | None:
    """None if ``target`` resolves, else why not. External links are not checked."""
    if re.match(r"^[a-z][a-z0-9+.-]*:", target, flags=re.I):  # http:, https:, mailto:
        return None
    path_part, _, anchor = target.partition("#")
    dest = (doc.path.parent / path_part).resolve() if path_part else doc.path
    if not dest.exists():
        return f"{target}: no such file {dest}"
    if ROOT not in dest.parents and dest != ROOT:
        return f"{target}: outside the repository"
    if anchor:
        if dest.suffix != ".md":
            return f"{target}: anchor into a non-Markdown file"
        target_doc = DOCS_PARSED.get(dest) or parse(dest)
        if anchor not in anchors(target_doc):
            return f"{target}: no heading with anchor #{anchor} in {dest.name}"
    return None


def expand_braces(word: str) -> list[str]:
    """Shell brace expansion: ``a{b,c}d`` -> ``abd``, ``acd`` (nested braces left as they are)."""
    m = re.search(r"\{([^{}]*,[^{}]*)\}", word)
    if not m:
        return [word]
    head, tail = word[: m.start()], word[m.end() :]
    return list(
        itertools.chain.from_iterable(
            expand_braces(head + alt + tail) for alt in m.group(1).split(",")
        )
    )


def repo_paths(span: str) -> list[str]:
    """The words of an inline code span that look like paths into the repository."""
    out = []
    for word in span.split():
        word = word.strip("\"'(),;:")
        word = word.split("::", 1)[0]  # pytest node ids
        if word.startswith(PATH_PREFIXES):
            out.append(word)
    return out


def path_exists(word: str) -> bool:
    for candidate in expand_braces(word):
        candidate = re.sub(r"<[^>]*>", "*", candidate)  # placeholders: `commands/<name>.py`
        if any(ch in candidate for ch in "*?["):
            if not glob.glob(str(ROOT / candidate)):
                return False
        elif not (ROOT / candidate).exists():
            return False
    return True


def resolve_dotted(name: str) -> bool:
    """``package.module.attr...`` imports and has each attribute."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def shell_commands(block: Block) -> list[tuple[int, list[str]]]:
    """(line, words) of every simple command of a shell block, continuations joined."""
    out: list[tuple[int, list[str]]] = []
    pending, first = "", 0
    for k, raw in enumerate(block.text.splitlines()):
        line = raw
        if block.lang == "console":
            if not line.startswith("$ ") and not pending:
                continue  # output
            line = line.removeprefix("$ ")
        if not pending:
            first = block.line + k
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        full, pending = pending + line, ""
        full = re.sub(r"(^|\s)#.*$", "", full)  # comments
        for segment in re.split(r"&&|\|\||[;|&()]", full):
            try:
                words = shlex.split(segment)
            except ValueError:
                words = segment.split()
            while words and (words[0] in {"do", "then", "else", "!"} or "=" in words[0]):
                words = words[1:]
            if words:
                out.append((first, words))
    return out


# -- the README -------------------------------------------------------------------------------


def test_readme_is_at_most_12_kib() -> None:
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes, more than {README_MAX_BYTES}"


def test_readme_first_block_is_make_demo_and_make_test() -> None:
    doc = DOCS_PARSED[README]
    assert doc.blocks, "README.md has no fenced block"
    first = doc.blocks[0]
    assert first.lang == "sh", f"README.md:{first.line}: first block is ```{first.lang}, not ```sh"
    commands = [line.split("#", 1)[0].strip() for line in first.text.splitlines()]
    assert "make demo" in commands, f"README.md:{first.line}: no `make demo` line"
    assert "make test" in commands, f"README.md:{first.line}: no `make test` line"


def test_every_docs_file_is_linked_from_the_readme() -> None:
    doc = DOCS_PARSED[README]
    linked = {(README.parent / t.partition("#")[0]).resolve() for _, t in links(doc)}
    missing = [str(p.relative_to(ROOT)) for p in DOCS if p.resolve() not in linked]
    assert not missing, f"README.md links none of: {missing}"


def test_there_are_docs() -> None:
    assert DOCS, "docs/*.md: no file"


# -- every Markdown file ----------------------------------------------------------------------


@pytest.mark.parametrize("path", FILES, ids=IDS)
def test_links_resolve(path: Path) -> None:
    doc = DOCS_PARSED[path]
    problems = [
        f"{doc.name}:{line}: {why}"
        for line, target in links(doc)
        if (why := resolve_link(doc, target)) is not None
    ]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("path", FILES, ids=IDS)
def test_no_duplicate_headings(path: Path) -> None:
    doc = DOCS_PARSED[path]
    seen: dict[str, int] = {}
    problems = []
    for k, line in enumerate(doc.prose, start=1):
        m = re.match(r"^\s{0,3}#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            anchor = github_anchor(m.group(1))
            if anchor in seen:
                problems.append(f"{doc.name}:{k}: #{anchor} also at line {seen[anchor]}")
            seen.setdefault(anchor, k)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("path", FILES, ids=IDS)
def test_backticked_paths_exist(path: Path) -> None:
    doc = DOCS_PARSED[path]
    problems = [
        f"{doc.name}:{line}: `{word}` does not exist"
        for line, span in inline_code(doc)
        for word in repo_paths(span)
        if not path_exists(word)
    ]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("path", FILES, ids=IDS)
def test_backticked_module_names_import(path: Path) -> None:
    """`groundstation.x.y`, `protocols.x.Y`, `sim_vehicle.x.Y` in inline code name real things."""
    doc = DOCS_PARSED[path]
    packages = "|".join(PROJECT_PACKAGES)
    dotted = re.compile(rf"^(?:{packages})(?:\.[A-Za-z_]\w*)+")
    problems = []
    for line, span in inline_code(doc):
        m = dotted.match(span.strip())
        if m and not m.group(0).endswith(".py") and not resolve_dotted(m.group(0)):
            problems.append(f"{doc.name}:{line}: `{m.group(0)}` does not import")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("path", FILES, ids=IDS)
def test_python_blocks_compile_and_import(path: Path) -> None:
    doc = DOCS_PARSED[path]
    problems = []
    for block in (b for b in doc.blocks if b.lang in {"python", "py"}):
        where = f"{doc.name}:{block.line}"
        try:
            tree = compile(block.text, where, "exec", flags=ast.PyCF_ONLY_AST)
            compile(block.text, where, "exec")
        except SyntaxError as exc:
            problems.append(f"{doc.name}:{block.line - 1 + (exc.lineno or 1)}: {exc.msg}")
            continue
        for node in ast.walk(tree):
            line = f"{doc.name}:{block.line - 1 + node.lineno}" if hasattr(node, "lineno") else ""
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] in PROJECT_PACKAGES:
                        try:
                            importlib.import_module(alias.name)
                        except ImportError as exc:
                            problems.append(f"{line}: import {alias.name}: {exc}")
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                if node.module.split(".")[0] not in PROJECT_PACKAGES:
                    continue
                try:
                    module = importlib.import_module(node.module)
                except ImportError as exc:
                    problems.append(f"{line}: from {node.module}: {exc}")
                    continue
                for alias in node.names:
                    if hasattr(module, alias.name):
                        continue
                    try:
                        importlib.import_module(f"{node.module}.{alias.name}")
                    except ImportError:
                        problems.append(f"{line}: {node.module} has no {alias.name}")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("path", FILES, ids=IDS)
def test_shell_commands_exist(path: Path) -> None:
    doc = DOCS_PARSED[path]
    problems = []
    for block in (b for b in doc.blocks if b.lang in SHELL_LANGS):
        for line, words in shell_commands(block):
            program = words[0].rsplit("/", 1)[-1]
            if program == "groundstation" and len(words) > 1 and not words[1].startswith("-"):
                if words[1] not in SUBCOMMANDS:
                    problems.append(f"{doc.name}:{line}: no subcommand `groundstation {words[1]}`")
            elif program == "groundstation" and len(words) == 1:
                problems.append(f"{doc.name}:{line}: `groundstation` without a subcommand")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("path", FILES, ids=IDS)
def test_bench_modules_exist(path: Path) -> None:
    """Every `python -m bench.X`, in a shell block or inline, names an existing bench/X.py."""
    doc = DOCS_PARSED[path]
    text = "\n".join(doc.lines)
    problems = [
        f"{doc.name}:{line_of(text, m.start())}: no bench/{m.group(1)}.py"
        for m in re.finditer(r"python\S*\s+-m\s+bench\.(\w+)", text)
        if not (ROOT / "bench" / f"{m.group(1)}.py").is_file()
    ]
    assert not problems, "\n".join(problems)


# -- the checker itself -----------------------------------------------------------------------


def test_github_anchor_rules() -> None:
    assert github_anchor("The `[mission]` section") == "the-mission-section"
    assert github_anchor("Decentralised mode: one agent per vehicle over Zenoh") == (
        "decentralised-mode-one-agent-per-vehicle-over-zenoh"
    )
    assert github_anchor("One agent's ingest") == "one-agents-ingest"
    assert github_anchor("Launch, staging, coverage and landing") == (
        "launch-staging-coverage-and-landing"
    )


def test_brace_expansion_and_placeholders() -> None:
    assert expand_braces("tests/test_{live,agent}_e2e.py") == [
        "tests/test_live_e2e.py",
        "tests/test_agent_e2e.py",
    ]
    assert path_exists("tests/test_{live,agent}_e2e.py")
    assert path_exists("groundstation/commands/<name>.py")
    assert not path_exists("groundstation/no_such_module.py")
    assert not path_exists("tests/test_{live,nothing}_e2e.py")


def test_shell_parsing() -> None:
    block = Block(
        "sh",
        10,
        "for i in 0 1; do\n  groundstation agent x.toml --vehicle tcp:h:$i &\ndone\n"
        ".venv/bin/groundstation run \\\n  m.toml  # comment\nX=1 groundstation nope",
    )
    got = [(line, words[:2]) for line, words in shell_commands(block)]
    assert (11, ["groundstation", "agent"]) in got
    assert (13, [".venv/bin/groundstation", "run"]) in got
    assert (15, ["groundstation", "nope"]) in got
