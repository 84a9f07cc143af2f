"""The docs: every relative link of README.md and docs/*.md resolves, every command in the README's
shell blocks names something that exists, and `make readme` regenerates the generated blocks of
the README and of the docs pages in one run.

The helpers work on strings, so that a bad link and a bad command are tested as such; the tests of
the committed files report each problem as ``file:line: what is missing``.
"""

from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
import tomllib
import unicodedata
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib.util import find_spec
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

FENCE = re.compile(r"^\s{0,3}(`{3,}|~{3,})\s*([\w+-]*)")
HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
INLINE_CODE = re.compile(r"(`+)((?:(?!\n[ \t]*\n).)+?)\1", re.DOTALL)
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$")
SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")
SHELL_LANGS = {"bash", "sh", "shell", "console", "zsh"}


# --- Markdown --------------------------------------------------------------------------------

def fenced_blocks(text: str) -> Iterator[tuple[str, list[tuple[int, str]]]]:
    """Each fenced code block of ``text``: its language and its lines, numbered from 1 as in the
    file."""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        fence, lang = opening.group(1), opening.group(2).lower()
        body = []
        i += 1
        while i < len(lines) and not lines[i].strip().startswith(fence[0] * len(fence)):
            body.append((i + 1, lines[i]))
            i += 1
        yield lang, body
        i += 1


def prose_lines(text: str) -> Iterator[tuple[int, str]]:
    """The lines of ``text`` outside fenced code blocks, numbered from 1."""
    inside: str | None = None
    for number, line in enumerate(text.splitlines(), 1):
        opening = FENCE.match(line)
        if inside is None and opening:
            inside = opening.group(1)
        elif inside is not None and line.strip().startswith(inside[0] * len(inside)):
            inside = None
        elif inside is None:
            yield number, line


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: its text as rendered (links by their text, code without
    backticks), lowercased, every character but letters, digits, marks, '_', '-' and spaces
    removed, each space turned into '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    text = re.sub(r"<[^>]+>", "", text).lower()
    kept = "".join(ch for ch in text if ch in " -" or unicodedata.category(ch)[0] in "LMN"
                   or unicodedata.category(ch) == "Pc")
    return kept.replace(" ", "-")


def anchors(text: str) -> set[str]:
    """The anchors of every heading of ``text`` (outside code blocks); a repeated heading gets
    ``-1``, ``-2``, ... as on GitHub."""
    seen: dict[str, int] = {}
    found = set()
    for _, line in prose_lines(text):
        match = HEADING.match(line)
        if not match:
            continue
        slug = github_slug(match.group(2))
        if slug in seen:
            seen[slug] += 1
            found.add(f"{slug}-{seen[slug]}")
        else:
            seen[slug] = 0
            found.add(slug)
    return found


def links(text: str) -> Iterator[tuple[int, str]]:
    """Every link and image target of ``text`` with the line it starts on, leaving out code blocks
    and inline code; a link's text may run over several lines."""
    lines = text.splitlines()
    prose = dict(prose_lines(text))
    kept = "\n".join(prose.get(number, "") for number in range(1, len(lines) + 1))
    kept = INLINE_CODE.sub(lambda m: "\n" * m.group(0).count("\n"), kept)
    for match in LINK.finditer(kept):
        yield kept.count("\n", 0, match.start()) + 1, match.group(1)
    for number, line in prose.items():
        reference = REFERENCE.match(line)
        if reference:
            yield number, reference.group(1)


def link_problems(text: str, where: Path, root: Path) -> list[str]:
    """What is wrong with each relative link of ``text`` (the file ``where``): a target file that
    does not exist, or an anchor that no heading of the target Markdown file has."""
    problems = []
    for number, target in sorted(links(text)):
        if not target or SCHEME.match(target):
            continue
        path_part, _, anchor = target.partition("#")
        name = f"{where.relative_to(root) if where.is_relative_to(root) else where}:{number}"
        if path_part.startswith("/"):
            problems.append(f"{name}: link '{target}' is absolute; use a relative path")
            continue
        path = (where.parent / unquote(path_part)).resolve() if path_part else where
        if not path.exists():
            shown = path.relative_to(root) if path.is_relative_to(root) else path
            problems.append(f"{name}: link '{target}': {shown} does not exist")
            continue
        if anchor and path.suffix == ".md":
            if anchor not in anchors(path.read_text(encoding="utf-8")):
                problems.append(f"{name}: link '{target}': no heading of {path.name} has the "
                                f"anchor '#{anchor}'")
    return problems


# --- Commands --------------------------------------------------------------------------------

def shell_commands(text: str) -> Iterator[tuple[int, str]]:
    """The commands of the shell blocks (bash, sh, console...) of ``text`` with their lines:
    comment lines, blank lines and the continuation lines after a trailing backslash are
    skipped; a console block's commands are its ``$ `` lines."""
    for lang, body in fenced_blocks(text):
        if lang not in SHELL_LANGS:
            continue
        continued = False
        for number, line in body:
            stripped = line.strip()
            if continued:
                continued = stripped.endswith("\\")
                continue
            if lang == "console":
                if not stripped.startswith("$ "):
                    continue
                stripped = stripped[2:].strip()
            continued = stripped.endswith("\\")
            if continued:
                stripped = stripped[:-1].rstrip()
            if stripped and not stripped.startswith("#"):
                yield number, stripped


SHELL_WORDS = {"for", "while", "until", "if", "then", "else", "elif", "fi", "do", "done", "case",
               "esac", "in", "!", "{", "}"}
WRAPPERS = {"time", "nice", "taskset", "env", "sudo", "command", "exec"}
KNOWN_TOOLS = {"dvc", "git", "source", ".", "cd", "pip", "pip3", "export", "torchrun", "cat", "ls",
               "echo", "md5sum", "sha256sum", "wc", "grep", "sed", "head", "tail", "bash", "sh",
               "mkdir", "rm", "cp", "mv", "ln", "tar", "unzip", "curl", "wget", "nvidia-smi",
               "kill", "ps", "true", "false", "test", "which", "diff", "sort", "uniq", "xargs",
               "find", "touch", "chmod", "pytest", "python3.11", "uptime", "nproc", "lscpu"}
PYTHONS = {"python", "python3", "$(PY)"}
PROJECT_DIRS = ("scripts/", "benchmarks/", "stages/", "tests/", "src/")


def simple_commands(command: str) -> list[list[str]]:
    """The simple commands of a shell line: its words, split at ``;``, ``&&``, ``||``, ``|``,
    ``&`` and parentheses (process substitution's inner command included), with redirections and
    their targets, and a trailing comment, dropped. Raises ValueError on unbalanced quotes."""
    lexer = shlex.shlex(command, posix=True, punctuation_chars=";&|<>()")
    lexer.whitespace_split = True
    lexer.commenters = ""
    parts: list[list[str]] = [[]]
    drop_next = False
    for token in lexer:
        if drop_next:
            drop_next = False
        elif token.startswith("#"):
            break
        elif token and set(token) <= set(";&|()<>"):
            if set(token) & set(";|()") or token in ("&&", "&"):
                parts.append([])
            else:   # a redirection: <, >, >>, >&, &>
                drop_next = True
        else:
            parts[-1].append(token)
    return [words for words in parts if words]


def make_targets(makefile: Path) -> set[str]:
    """The targets a Makefile defines (rules and ``.PHONY`` entries)."""
    targets = set()
    for line in makefile.read_text(encoding="utf-8").splitlines():
        rule = re.match(r"^([A-Za-z0-9_./$()-][^:=\s]*(?:\s+[^:=\s]+)*)\s*:(?!=)", line)
        if rule and not line.startswith("\t"):
            targets.update(t for t in rule.group(1).split() if not t.startswith("."))
        if line.startswith(".PHONY:"):
            targets.update(line.split(":", 1)[1].split())
    return targets


def parser_tree(parser: argparse.ArgumentParser) -> dict:
    """An argparse parser's subcommands, nested: ``{name: {subname: {...}}}``."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return {name: parser_tree(sub) for name, sub in action.choices.items()}
    return {}


def cli_commands(root: Path) -> dict[str, dict]:
    """The console entry points of ``pyproject.toml`` and their subcommands: the parser of
    ``shapepose.cli.build_parser`` where it imports, else the names ``add_parser`` is given in
    ``src/shapepose/cli.py``."""
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"].get("scripts", {})
    tree: dict[str, dict] = {}
    for name, target in scripts.items():
        module, _, func = target.partition(":")
        try:
            cli = __import__(module, fromlist=["build_parser"])
            tree[name] = parser_tree(cli.build_parser())
        except Exception:   # noqa: BLE001 - a broken import still leaves the grep
            source = root / "src" / (module.replace(".", "/") + ".py")
            found = re.findall(r"add_parser\(\s*['\"]([\w-]+)['\"]", source.read_text()) \
                if source.is_file() else []
            tree[name] = {sub: {} for sub in found}
    return tree


@dataclass
class Project:
    """What a command may name: the Makefile's targets, the console entry points, the root."""
    root: Path
    targets: set[str] = field(default_factory=set)
    clis: dict[str, dict] = field(default_factory=dict)

    @classmethod
    def of(cls, root: Path) -> Project:
        return cls(root, make_targets(root / "Makefile"), cli_commands(root))


def _module_exists(module: str, root: Path) -> bool:
    base = root / module.replace(".", "/")
    for where in (base, root / "src" / module.replace(".", "/")):
        if where.with_suffix(".py").is_file() or (where / "__init__.py").is_file() \
                or (where / "__main__.py").is_file():
            return True
    try:
        return find_spec(module.split(".")[0]) is not None
    except (ImportError, ValueError):
        return False


def _python_problem(args: list[str], project: Project) -> str | None:
    i = 0
    while i < len(args):
        arg = args[i]
        if arg == "-m":
            if i + 1 >= len(args):
                return "python -m without a module"
            module = args[i + 1]
            return None if _module_exists(module, project.root) else f"no module '{module}'"
        if arg == "-c":
            return None
        if arg in ("-X", "-W"):
            i += 2
            continue
        if arg.startswith("-"):
            i += 1
            continue
        return None if (project.root / arg).is_file() else f"no file {arg}"
    return None


def command_problem(words: list[str], project: Project) -> str | None:
    """What a simple command names that does not exist (None when all of it does)."""
    words = list(words)
    if words[0] in ("for", "case", "select"):   # `for NAME in WORDS`: no command to check
        return None
    while words:
        word = words[0]
        if re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", word) or word in SHELL_WORDS:
            words.pop(0)
        elif word in WRAPPERS:
            words.pop(0)
            while words and (words[0].startswith("-") or re.fullmatch(r"[\d,-]+", words[0])):
                words.pop(0)
        else:
            break
    if not words:
        return None
    head, args = words[0], words[1:]
    name = head.rsplit("/", 1)[-1]
    if name == "make":
        missing = [a for a in args if not a.startswith("-") and "=" not in a
                   and a not in project.targets]
        return f"no make target {', '.join(missing)}" if missing else None
    if head in PYTHONS or (head.startswith(".venv/bin/") and name.startswith("python")):
        return _python_problem(args, project)
    if name in project.clis:
        tree, parent = project.clis[name], name
        for arg in args:
            if arg.startswith("-") or not tree:
                break
            if arg not in tree:
                return f"'{parent}' has no subcommand '{arg}' (it has {', '.join(sorted(tree))})"
            tree, parent = tree[arg], arg
        return None
    if "/" in head and not head.startswith(".venv/bin/"):
        if not (project.root / head).is_file():
            return f"no file {head}"
    elif name not in KNOWN_TOOLS:
        return f"unknown command '{head}'"
    for arg in args:   # a project script handed to a tool (torchrun stages/X.py, pytest tests/X.py)
        path = arg.split("::")[0]
        if path.startswith(PROJECT_DIRS) and not (project.root / path).exists():
            return f"no file {path}"
    return None


def command_problems(text: str, where: str, project: Project) -> list[str]:
    """``where:line: ...`` for each command of ``text``'s shell blocks that names something
    missing."""
    problems = []
    for number, command in shell_commands(text):
        try:
            commands = simple_commands(command)
        except ValueError as exc:
            problems.append(f"{where}:{number}: cannot parse '{command}': {exc}")
            continue
        for words in commands:
            problem = command_problem(words, project)
            if problem:
                problems.append(f"{where}:{number}: '{command}': {problem}")
    return problems


# --- The helpers, on constructed strings -----------------------------------------------------

def test_github_slugs_follow_githubs_rules() -> None:
    assert github_slug("Per-stage wall times (cpu profile, 2 cores)") == \
        "per-stage-wall-times-cpu-profile-2-cores"
    assert github_slug("Real PASCAL3D+ and ObjectNet3D") == "real-pascal3d-and-objectnet3d"
    assert github_slug("What these numbers say (and do not)") == "what-these-numbers-say-and-do-not"
    assert github_slug("`cut_crops`' grid, Acc_π/6") == "cut_crops-grid-acc_π6"
    assert github_slug("See [the page](x.md) now") == "see-the-page-now"
    assert anchors("# A\n\n## A\n\n```\n# not a heading\n```\n## A\n## B b\n") == \
        {"a", "a-1", "a-2", "b-b"}


def test_a_bad_link_is_caught(tmp_path: Path) -> None:
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "page.md").write_text("# Page\n\n## Two words\n")
    readme = tmp_path / "README.md"
    text = ("# Title\n\n"
            "[good](docs/page.md) [anchor](docs/page.md#two-words) [self](#title)\n"
            "![figure](docs/missing.png) and [web](https://example.com)\n"
            "[bad anchor](docs/page.md#three-words) `[in code](nowhere.md)`\n"
            "```\n[in a block](nowhere.md)\n```\n"
            "[bad self](#nothing)\n"
            "[ref]: docs/gone.md\n")
    readme.write_text(text)
    problems = link_problems(text, readme, tmp_path)
    assert problems == [
        "README.md:4: link 'docs/missing.png': docs/missing.png does not exist",
        "README.md:5: link 'docs/page.md#three-words': no heading of page.md has the anchor "
        "'#three-words'",
        "README.md:9: link '#nothing': no heading of README.md has the anchor '#nothing'",
        "README.md:10: link 'docs/gone.md': docs/gone.md does not exist",
    ]
    page = tmp_path / "docs" / "page.md"
    assert link_problems("[up](../README.md#title) [down](page.md)", page, tmp_path) == []


def test_shell_commands_skip_comments_continuations_and_other_blocks() -> None:
    text = ("```bash\n# a comment\nmake test   # trailing\n\npython scripts/a.py \\\n"
            "  --not-a-command\n```\n```\nnot-shell\n```\n"
            "```console\n$ dvc repro\noutput line\n```\n")
    assert list(shell_commands(text)) == [(3, "make test   # trailing"),
                                          (5, "python scripts/a.py"), (12, "dvc repro")]
    assert simple_commands("A=1 time make x && cat <(git show HEAD:f) > out; echo 'a;b'") == \
        [["A=1", "time", "make", "x"], ["cat"], ["git", "show", "HEAD:f"], ["echo", "a;b"]]


def test_a_bad_command_is_caught(tmp_path: Path) -> None:
    (tmp_path / "Makefile").write_text(".PHONY: test repro\nrepro: setup\n\tx\ntest:\n\ty\n")
    for folder in ("scripts", "benchmarks", "stages", "tests"):
        (tmp_path / folder).mkdir()
    (tmp_path / "scripts" / "tool.py").write_text("")
    (tmp_path / "benchmarks" / "__main__.py").write_text("")
    (tmp_path / "benchmarks" / "bench_x.py").write_text("")
    (tmp_path / "stages" / "train.py").write_text("")
    project = Project(tmp_path, make_targets(tmp_path / "Makefile"),
                      {"shapepose": {"predict": {}, "check": {"fit": {}, "metric": {}}}})
    assert project.targets == {"repro", "test"}
    good = ("```bash\nmake repro\nmake test JOBS=1\npython scripts/tool.py --x 1\n"
            "python -m benchmarks\npython benchmarks/bench_x.py\n.venv/bin/python stages/train.py\n"
            "shapepose predict a.jpg --box 1,2,3,4\nshapepose check fit --variants a b\n"
            "dvc exp run -S 'a=b'\nsource .venv/bin/activate\nfor s in 1 2; do dvc exp run -S s=$s; done\n"
            "CUDA_VISIBLE_DEVICES=0 torchrun --nproc-per-node=2 stages/train.py\n"
            "python -m shapepose_not_here_but_pip -c 1 || true\n```\n")
    problems = command_problems(good, "README.md", project)
    assert problems == ["README.md:14: 'python -m shapepose_not_here_but_pip -c 1 || true': no "
                        "module 'shapepose_not_here_but_pip'"]
    bad = ("```bash\nmake reproduce\npython scripts/gone.py\nshapepose check fitt\n"
           "shapepose train\nfrobnicate --now\ntorchrun stages/gone.py\nmake test\n"
           "echo 'unbalanced\n```\n")
    assert command_problems(bad, "README.md", project) == [
        "README.md:2: 'make reproduce': no make target reproduce",
        "README.md:3: 'python scripts/gone.py': no file scripts/gone.py",
        "README.md:4: 'shapepose check fitt': 'check' has no subcommand 'fitt' (it has fit, metric)",
        "README.md:5: 'shapepose train': 'shapepose' has no subcommand 'train' (it has check, predict)",
        "README.md:6: 'frobnicate --now': unknown command 'frobnicate'",
        "README.md:7: 'torchrun stages/gone.py': no file stages/gone.py",
        "README.md:9: cannot parse 'echo 'unbalanced': No closing quotation",
    ]


def test_the_console_entry_point_falls_back_to_the_subcommand_names_in_cli_py(tmp_path: Path) -> None:
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "x"\n[project.scripts]\n'
                                             'tool = "no_such_package_here.cli:main"\n')
    (tmp_path / "src" / "no_such_package_here").mkdir(parents=True)
    (tmp_path / "src" / "no_such_package_here" / "cli.py").write_text(
        'sub.add_parser("predict", help="x")\nsub.add_parser(\n    "check")\n')
    assert cli_commands(tmp_path) == {"tool": {"predict": {}, "check": {}}}


# --- The committed docs ----------------------------------------------------------------------

@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_resolves(page: Path) -> None:
    problems = link_problems(page.read_text(encoding="utf-8"), page, ROOT)
    assert not problems, "\n".join(problems)


def test_every_readme_command_names_something_that_exists() -> None:
    project = Project.of(ROOT)
    assert "shapepose" in project.clis and "predict" in project.clis["shapepose"]
    problems = command_problems((ROOT / "README.md").read_text(encoding="utf-8"), "README.md",
                                project)
    assert not problems, "\n".join(problems)


def test_the_readme_is_a_manual_of_at_most_400_lines_with_every_docs_page_linked() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 400, "README.md: keep it at most 400 lines; move a topic to docs/"
    linked = {(ROOT / target.partition("#")[0]).resolve() for _, target in links(text)
              if not SCHEME.match(target)}
    unlinked = [p.name for p in PAGES[1:] if p.resolve() not in linked]
    assert not unlinked, f"README.md links no docs page {', '.join(unlinked)}"
    assert text.index("make repro") < text.index("## Results"), "the two commands come first"
    assert text.index("make test") < text.index("## Results"), "the two commands come first"


# --- make readme: the README and the docs pages -------------------------------------------------

def _reports(root: Path) -> Path:
    """A reports/ folder with every table the results block needs, one figure and the two
    file blocks' reports."""
    from shapepose.reporting.readme import SECTIONS

    tables = root / "reports" / "tables"
    tables.mkdir(parents=True)
    for name, _ in SECTIONS:
        (tables / f"{name}.md").write_text(f"| {name} |\n|---|\n| 1 |\n")
    (root / "reports" / "figures").mkdir()
    (root / "reports" / "figures" / "error_cdf.png").write_bytes(b"png")
    (root / "reports" / "stage_times.md").write_text("| stage | s |\n|---|---|\n| `x` | 1 |\n")
    (root / "reports" / "seed_sweep.md").write_text("| claim | verdict |\n|---|---|\n| a | holds |\n")
    return tables


def test_make_readme_regenerates_the_blocks_of_the_readme_and_of_the_docs_pages(tmp_path: Path) -> None:
    from shapepose.reporting.readme import BEGIN, END, update_all

    tables = _reports(tmp_path)
    (tmp_path / "docs").mkdir()
    readme = tmp_path / "README.md"
    readme.write_text(f"# T\n\n{BEGIN}\nold\n{END}\n\nafter\n")
    results = tmp_path / "docs" / "results.md"
    results.write_text("# R\n\n<!-- claims:begin -->\nold\n<!-- claims:end -->\nend\n")
    perf = tmp_path / "docs" / "performance.md"
    perf.write_text(f"<!-- stage-times:begin -->\n<!-- stage-times:end -->\n{BEGIN}\n{END}\n")
    plain = tmp_path / "docs" / "plain.md"
    plain.write_text("# No markers, and `make readme` leaves it alone\n")

    changed = update_all(readme, tables)
    assert changed == {readme: True, perf: True, results: True}
    assert "| pose_ablation |" in readme.read_text() and "\nold\n" not in readme.read_text()
    assert "![Rotation error CDF](reports/figures/error_cdf.png)" in readme.read_text()
    assert results.read_text() == ("# R\n\n<!-- claims:begin -->\n\n| claim | verdict |\n|---|---|\n"
                                   "| a | holds |\n\n<!-- claims:end -->\nend\n")
    assert "| `x` | 1 |" in perf.read_text()
    assert "![Rotation error CDF](../reports/figures/error_cdf.png)" in perf.read_text()
    assert plain.read_text() == "# No markers, and `make readme` leaves it alone\n"
    first = {p: p.read_text() for p in (readme, results, perf)}
    assert update_all(readme, tables) == {readme: False, perf: False, results: False}
    assert {p: p.read_text() for p in first} == first


def test_make_readme_writes_nothing_when_a_docs_page_has_a_bad_block(tmp_path: Path) -> None:
    from shapepose.reporting.readme import BEGIN, END, update_all
    from shapepose.errors import DataError

    tables = _reports(tmp_path)
    (tmp_path / "docs").mkdir()
    readme = tmp_path / "README.md"
    readme.write_text(f"{BEGIN}\n{END}\n")
    bad = tmp_path / "docs" / "bad.md"
    bad.write_text("<!-- claims:begin -->\n")
    with pytest.raises(DataError, match=r"bad\.md: expected one '<!-- claims:begin -->'"):
        update_all(readme, tables)
    assert readme.read_text() == f"{BEGIN}\n{END}\n" and bad.read_text() == "<!-- claims:begin -->\n"


def test_the_make_readme_command_takes_a_docs_folder(tmp_path: Path) -> None:
    from shapepose.reporting.readme import BEGIN, END

    _reports(tmp_path)
    (tmp_path / "pages").mkdir()
    (tmp_path / "README.md").write_text(f"{BEGIN}\n{END}\n")
    (tmp_path / "pages" / "p.md").write_text("<!-- claims:begin -->\n<!-- claims:end -->\n")
    done = subprocess.run([sys.executable, "-m", "shapepose.reporting.readme", "README.md",
                           "reports/tables", "--docs", "pages"], cwd=tmp_path, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["README.md: generated sections updated",
                                        "pages/p.md: generated sections updated"]
    assert "| a | holds |" in (tmp_path / "pages" / "p.md").read_text()


def test_the_makefile_regenerates_the_docs_pages_too() -> None:
    makefile = (ROOT / "Makefile").read_text()
    for target in ("readme", "repro"):
        recipe = makefile.split(f"\n{target}:", 1)[1].split("\n\n", 1)[0]
        assert "-m shapepose.reporting.readme README.md reports/tables --docs docs" in recipe, target
