"""The documentation: README.md stays short, every relative link in the Markdown docs resolves, every ``dlnet``
command line in their bash blocks names a real command with options it has (read from the live Typer app, so new
commands and options are known at once), and no text file of the repository dates its content by a numbered work
period."""

from __future__ import annotations

import functools
import re
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
README_MAX_LINES = 300


def doc_files() -> list[Path]:
    """README.md, every docs/*.md, and the model card and example READMEs."""
    extra = [ROOT / "weights" / "README.md", *sorted((ROOT / "examples").glob("*/README.md"))]
    files = [README, *sorted((ROOT / "docs").glob("*.md")), *extra]
    return [p for p in files if p.is_file()]


DOCS = doc_files()
DOC_IDS = [str(p.relative_to(ROOT)) for p in DOCS]

# --------------------------------------------------------------------------------------------------------- parsing
FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([\w+-]*)")
SHELL_LANGS = {"bash", "sh", "shell", "console", "zsh"}


def fenced_blocks(text: str) -> list[tuple[str, int, list[str]]]:
    """``(language, first line number, lines)`` of every fenced code block of a Markdown text."""
    blocks, lines = [], text.splitlines()
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, lang, start, body = m.group(2), m.group(3).lower(), i + 2, []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence[0] * len(fence)):
            body.append(lines[i])
            i += 1
        blocks.append((lang, start, body))
        i += 1
    return blocks


def prose(text: str) -> str:
    """The text without fenced code blocks and inline code spans (links inside code are not links)."""
    out, in_fence, fence = [], False, ""
    for line in text.splitlines():
        m = FENCE.match(line)
        if in_fence:
            if line.strip().startswith(fence):
                in_fence = False
            out.append("")
            continue
        if m:
            in_fence, fence = True, m.group(2)[0] * len(m.group(2))
            out.append("")
            continue
        out.append(re.sub(r"(`+)(?:(?!\1).)+\1", "", line))
    return "\n".join(out)


LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+[\"'][^)]*[\"'])?\s*\)")
REF_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s|$)", re.M)
HTML_LINK = re.compile(r"<(?:img|a|source)\b[^>]*?\b(?:src|href)\s*=\s*[\"']([^\"']+)[\"']", re.I)


def relative_links(text: str) -> list[tuple[int, str]]:
    """``(line number, target)`` of every link, image and reference definition that points into the repository."""
    body = prose(text)
    found = []
    for pattern in (LINK, REF_LINK, HTML_LINK):
        for m in pattern.finditer(body):
            target = m.group(1).strip()
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith(("#", "//")):
                continue  # http(s), mailto: and the like; anchors within the page
            found.append((body.count("\n", 0, m.start()) + 1, target))
    return found


def shell_lines(text: str) -> list[tuple[int, str]]:
    """``(line number, logical line)`` of the shell blocks, backslash continuations joined."""
    out = []
    for lang, start, body in fenced_blocks(text):
        if lang not in SHELL_LANGS:
            continue
        buf, first = "", None
        for k, line in enumerate(body):
            if first is None:
                first = start + k
            if line.rstrip().endswith("\\"):
                buf += line.rstrip()[:-1] + " "
                continue
            out.append((first, buf + line))
            buf, first = "", None
        if buf:
            out.append((first, buf))
    return out


SEPARATORS = {"&&", "||", ";", "|", "&", "(", ")", ";;", "|&"}
ENV_ASSIGNMENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*=")
PREFIXES = {"time", "nice", "sudo", "exec", "env", "then", "do", "!"}


def tokens(line: str) -> list[str]:
    """Shell words of a line (comments dropped, ``&&`` / ``|`` / ``;`` / parentheses as their own tokens)."""
    line = re.sub(r"^\s*\$\s+", "", line)  # a console prompt
    lex = shlex.shlex(line, posix=True, punctuation_chars=True)
    lex.whitespace_split = True
    lex.commenters = "#"
    try:
        return list(lex)
    except ValueError:  # unbalanced quotes: fall back to whitespace
        return line.split("#", 1)[0].split()


def dlnet_invocations(line: str) -> list[list[str]]:
    """The argument lists of every ``dlnet ...`` or ``python -m dlnet_cli ...`` on a shell line."""
    calls, segment = [], []
    for tok in [*tokens(line), ";"]:
        if tok not in SEPARATORS:
            segment.append(tok)
            continue
        words = list(segment)
        segment = []
        while words and (ENV_ASSIGNMENT.match(words[0]) or words[0] in PREFIXES):
            words.pop(0)
        if not words:
            continue
        if words[0] == "dlnet" or words[0].endswith("/dlnet"):
            calls.append(words[1:])
        else:
            for k in range(len(words) - 1):
                if words[k] == "-m" and words[k + 1] == "dlnet_cli":
                    calls.append(words[k + 2:])
                    break
    return calls


# ------------------------------------------------------------------------------------------------------------- CLI
@functools.cache
def cli_root():
    """The click command tree of the live Typer app."""
    import typer

    from dlnet_cli.cli.app import app

    return typer.main.get_command(app)


def option_names(cmd) -> set[str]:
    """Every spelling of every option of a click command (``--x``, ``-x``, ``--no-x``), and the help options."""
    names = {"--help", "-h"}
    for p in cmd.params:
        if getattr(p, "param_type_name", "") == "option":
            names.update(p.opts)
            names.update(p.secondary_opts)
    return names


OPTION = re.compile(r"^--?[A-Za-z][\w-]*")


def check_invocation(args: list[str]) -> str | None:
    """Why ``dlnet ARGS`` names no existing subcommand or an option its command lacks, or None when it is fine."""
    cmd, path, rest = cli_root(), ["dlnet"], list(args)
    while hasattr(cmd, "commands"):  # a group: its own options, then a subcommand
        while rest and OPTION.match(rest[0]) and rest[0].split("=")[0] in option_names(cmd):
            rest.pop(0)
        if not rest:
            return None if len(path) == 1 else f"`{' '.join(path)}` without a subcommand"
        name = rest.pop(0)
        if name in ("--help", "-h"):
            return None
        if name not in cmd.commands:
            return f"`{' '.join(path)}` has no subcommand {name!r} (it has: {', '.join(sorted(cmd.commands))})"
        cmd, path = cmd.commands[name], [*path, name]
    known = option_names(cmd)
    for tok in rest:
        word = tok.strip("[]{}")
        m = OPTION.match(word)
        if m and m.group(0) not in known:
            return f"`{' '.join(path)}` has no option {m.group(0)}"
    return None


# ----------------------------------------------------------------------------------------------------------- tests
def test_readme_is_short():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}); move the detail to docs/"


@pytest.mark.parametrize("doc", DOCS, ids=DOC_IDS)
def test_relative_links_resolve(doc):
    missing = []
    for line, target in relative_links(doc.read_text(encoding="utf-8")):
        path = re.split(r"[#?]", target, maxsplit=1)[0]
        if not path:
            continue
        resolved = (ROOT / path.lstrip("/")) if path.startswith("/") else (doc.parent / path)
        if not resolved.exists():
            missing.append(f"{doc.relative_to(ROOT)}:{line}: {target}")
    assert not missing, "links to files that do not exist:\n" + "\n".join(missing)


@pytest.mark.parametrize("doc", DOCS, ids=DOC_IDS)
def test_dlnet_examples_match_the_cli(doc):
    wrong = []
    for line, text in shell_lines(doc.read_text(encoding="utf-8")):
        for args in dlnet_invocations(text):
            why = check_invocation(args)
            if why:
                wrong.append(f"{doc.relative_to(ROOT)}:{line}: {why}\n    {text.strip()}")
    assert not wrong, "examples that the CLI would reject:\n" + "\n".join(wrong)


def test_the_checks_catch_what_they_should():
    """The parsers on known input: a wrong subcommand or option is reported, sub-subcommands and bracketed options
    are read, continuations and ``&&`` are followed, code spans hold no links."""
    assert check_invocation(["eval", "depth", "--images", "x", "--gt", "y"]) is None
    assert check_invocation(["export", "colmap", "run", "out", "--step", "4"]) is None
    assert check_invocation(["bench", "[--variant", "LL|CC]", "[--threads", "2]"]) is None
    assert check_invocation(["--debug", "depth", "v.mp4", "-o=out"]) is None
    assert "no subcommand 'nope'" in check_invocation(["nope"])
    assert "no subcommand 'depthh'" in check_invocation(["eval", "depthh"])
    assert "no option --no-such-option" in check_invocation(["depth", "v.mp4", "--no-such-option"])
    text = "```bash\nA=1 dlnet synth d --seed 1 \\\n  --frames 3 && python -m dlnet_cli eval trajectory a b  # x\n```\n"
    [(line, joined)] = shell_lines(text)
    assert line == 2
    assert dlnet_invocations(joined) == [
        ["synth", "d", "--seed", "1", "--frames", "3"], ["eval", "trajectory", "a", "b"]
    ]
    links = relative_links("[a](docs/x.md#h) `[b](no.md)` ![c](img.png \"t\") [d](https://e.org) [e](#top)\n")
    assert [t for _, t in links] == ["docs/x.md#h", "img.png"]


WORK_PERIOD = re.compile(r"\bsessions?[\s-]+\d", re.I)


def repository_text_files() -> list[Path]:
    """Tracked files and new ones that are not ignored (what a commit would hold), binary files left out."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                             capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    files = []
    for name in sorted(set(out.decode("utf-8", "replace").split("\0")) - {""}):
        path = ROOT / name
        if not path.is_file():
            continue  # deleted in the working tree
        head = path.read_bytes()[:8192]
        if b"\0" not in head:
            files.append(path)
    return files


def test_no_text_is_dated_by_a_work_period():
    hits = []
    for path in repository_text_files():
        for k, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if WORK_PERIOD.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{k}: {line.strip()[:120]}")
    assert not hits, "say what changed (the weights, a default), not when:\n" + "\n".join(hits)
