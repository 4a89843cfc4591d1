"""The README and docs/ say what the code does: every command they show runs as written.

Commands are read from the fenced code blocks (bash, sh, console or untagged) and from inline
code spans that start with `make ` or `python ` in README.md and docs/*.md; an inline span
after "Add" (`Add \\`x=1\\` to ...`) is added to the command shown last before it. Then:
- `make <target> VAR=...`: the target is one of the Makefile's, each variable passed is one
  the target (its prerequisites, the targets it runs) reads, and `ARGS=...` composes with
  train.py's config;
- `python -m <module> ...` and `python <script>.py ...`: the module or script imports and
  answers `--help` (run in this process, so the check takes seconds);
- the Hydra overrides on a `train.py` / `eval.py` / `prepare.py` / `predict.py` line compose
  with conf/ (placeholders such as `<root>` and `...` replaced by a temporary path; the
  first value of a swept `a,b`; nothing is trained);
- every relative link and image exists, and so does the heading a `#fragment` names.
- the imports of every ```python block import.
`CDR_DOCS_ROOT=<folder>` checks the README.md and docs/ of another folder (a copy) against this
checkout's Makefile and conf/: `CDR_DOCS_ROOT=/tmp/copy pytest tests/test_docs.py`."""

from __future__ import annotations

import ast
import contextlib
import importlib
import io
import os
import re
import runpy
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import ROOT

from cdr.data.table import schema_markdown

#: scripts the docs show that belong to other projects (YOLOv5's, Monodepth2's)
EXTERNAL_SCRIPTS = {"detect.py", "test_simple.py"}
#: the entry points whose arguments are Hydra overrides, and their primary config
HYDRA_SCRIPTS = {"train.py": "train", "eval.py": "eval", "prepare.py": "prepare",
                 "predict.py": "predict"}
#: the fences whose lines are shell commands
FENCE_LANGS = {"", "bash", "sh", "shell", "console"}


#: where the README.md and docs/ under test live (a copy can be checked: see above)
DOCS_ROOT = Path(os.environ.get("CDR_DOCS_ROOT", ROOT))


def doc_files(root: Path = DOCS_ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


# --- reading the docs ---------------------------------------------------------------------

@dataclass
class Command:
    file: str
    line: int
    text: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.text}"


FENCE = re.compile(r"^( *)```([\w+-]*)[^\n]*\n(.*?)^\1```", re.S | re.M)
INLINE = re.compile(r"(?<!`)`([^`\n]+(?:\n[^`\n]+)?)`(?!`)")  # one line break at most


def _logical_lines(block: str):
    """(offset, line) of a shell block's commands: continuations joined, comments and
    prompts stripped."""
    pending, start = "", None
    for k, raw in enumerate(block.splitlines()):
        line = raw.strip()
        if start is None:
            start = k
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line = pending + line
        pending, first, start = "", start, None
        line = re.sub(r"(^|\s)#.*$", "", line).strip()
        line = " ".join(re.sub(r"^\$\s+", "", line).split())
        if line:
            yield first, line


def commands(path: Path) -> list[Command]:
    text = path.read_text()
    name = path.name if path.parent.name != "docs" else f"docs/{path.name}"
    found: list[tuple[int, str]] = []
    spans = []
    for m in FENCE.finditer(text):
        spans.append(m.span())
        if m.group(2).lower() not in FENCE_LANGS:
            continue
        first = text.count("\n", 0, m.start(3))
        for offset, line in _logical_lines(m.group(3)):
            found.append((first + offset + 1, line))
    for m in INLINE.finditer(text):
        if any(a <= m.start() < b for a, b in spans):
            continue
        code = " ".join(m.group(1).split())
        lineno = text.count("\n", 0, m.start()) + 1
        before = text[max(0, m.start() - 5):m.start()]
        if re.search(r"\b[Aa]dd\s+$", before):
            earlier = [c for c in found if c[0] <= lineno]
            if earlier:
                last = max(earlier, key=lambda c: c[0])
                found.append((lineno, f"{last[1]} {code}"))
            continue
        if re.match(r"(make|python) ", code):
            found.append((lineno, code))
    found = [(n, re.sub(r"^(?:[A-Z_][A-Z0-9_]*=\S+\s+)+", "", t)) for n, t in found]  # VAR=x cmd
    return [Command(name, n, t) for n, t in sorted(found)
            if re.match(r"(make|python|\.venv/bin/python)\b", t)]


def all_commands(files) -> list[Command]:
    return [c for f in files for c in commands(f)]


# --- the Makefile -------------------------------------------------------------------------

VAR_REF = re.compile(r"\$\(([A-Za-z_][A-Za-z0-9_]*)\)|\$\((?:if|filter|filter-out|subst|strip"
                     r"|abspath|foreach) ?\$?\(?([A-Za-z_][A-Za-z0-9_]*)")


class Makefile:
    """Targets, and the variables each target reads, from the Makefile's text."""

    def __init__(self, path: Path):
        self.text = path.read_text().replace("\\\n", " ")
        self.vars: dict[str, str] = {}
        rules: dict[str, list[list[str]]] = {}  # target -> its rules' prerequisite and recipe lines
        current: list[str] | None = None
        for line in self.text.splitlines():
            if line.startswith("\t"):
                if current is not None:
                    current.append(line)
                continue
            if line.startswith("#") or not line.strip():
                continue
            current = None
            var = re.match(r"^(?:override )?([A-Za-z_][A-Za-z0-9_]*)\s*[?:+]?=(.*)$", line)
            if var:
                self.vars[var.group(1)] = (self.vars.get(var.group(1), "") + " "
                                           + var.group(2)).strip()
                continue
            rule = re.match(r"^([^:=#\s][^:=#]*?):(?!=)(.*)$", line)
            if rule and not re.match(r"(ifn?eq|ifn?def|else|endif|\.)", line):
                current = [rule.group(2)]
                for target in self._expand(rule.group(1)).split():
                    rules.setdefault(target, []).append(current)
        self.rules = {t: [line for part in parts for line in part] for t, parts in rules.items()}
        self.targets = {t for t in self.rules if not t.startswith((".", "$"))}

    def _expand(self, words: str) -> str:
        for _ in range(6):
            words = re.sub(r"\$\(([A-Za-z_][A-Za-z0-9_]*)\)",
                           lambda m: self.vars.get(m.group(1), m.group(0)), words)
        return words

    @staticmethod
    def _refs(text: str) -> set[str]:
        return {m.group(1) or m.group(2) for m in VAR_REF.finditer(text)}

    def reads(self, target: str) -> set[str]:
        """The variables read by the target's rules, its prerequisites' and those of the
        targets its recipe runs, with the variables those variables are made of."""
        seen, names, todo = set(), set(), [target]
        while todo:
            t = todo.pop()
            if t in seen:
                continue
            seen.add(t)
            for line in self.rules.get(t, []):
                names |= self._refs(line)
                todo += [w for w in re.split(r"[\s;|&]+", self._expand(line)) if w in self.rules]
        closure, todo = set(), list(names)
        while todo:
            name = todo.pop()
            if name not in closure:
                closure.add(name)
                todo += list(self._refs(self.vars.get(name, "")))
        return closure


def check_make(cmd: Command, makefile: Makefile, tmp: Path | None = None) -> str | None:
    words = [w.replace("\0", " ") for w in shlex.split(
        re.sub(r"<[^<>]*>", lambda m: m.group(0).replace(" ", "\0"), cmd.text))[1:]]
    targets = [w for w in words if "=" not in w and not w.startswith("-")]
    assigned = [w.split("=", 1)[0] for w in words if "=" in w and not w.startswith("-")]
    if not targets:
        return None  # `make` alone: the default goal (help)
    for target in targets:
        if target not in makefile.targets:
            return f"no target {target!r} in the Makefile"
    read = set().union(*(makefile.reads(t) for t in targets))
    for name in assigned:
        if name not in read:
            return f"make {' '.join(targets)} does not read {name}= (it reads {sorted(read)})"
    args = [w.split("=", 1)[1] for w in words if w.startswith("ARGS=")]
    if args and tmp is not None:  # ARGS go to train.py: they must compose with it
        try:
            value = re.sub(r"(?<!\S)(\.\.\.|…)(?!\S)", "", args[0])  # ARGS=...: any
            compose_overrides("train", shlex.split(_placeholders(value, tmp)), tmp)
        except Exception as error:  # noqa: BLE001  (reported as the failure)
            return f"ARGS do not compose with conf/train.yaml: {type(error).__name__}: " \
                   f"{str(error).splitlines()[0]}"
    return None


# --- python commands ----------------------------------------------------------------------

def _placeholders(value: str, tmp: Path) -> str:
    value = re.sub(r"<[^<>]*>", str(tmp / "x"), value)
    value = value.replace("…", str(tmp / "x"))
    return re.sub(r"(?<![.\w])\.\.\.(?![.\w])", str(tmp / "x"), value)


def run_help(argv0: str, module: bool) -> tuple[int, str]:
    """Import the module (or run the script) with `--help`, in this process: (exit code,
    output)."""
    from hydra.core.global_hydra import GlobalHydra

    out = io.StringIO()
    old_argv, old_environ = sys.argv, dict(os.environ)
    sys.argv = [argv0, "--help"]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            try:
                if module:
                    runpy.run_module(argv0, run_name="__main__", alter_sys=False)
                else:
                    runpy.run_path(str(ROOT / argv0), run_name="__main__")
                code = 0 if out.getvalue().strip() else 1  # ran without printing any help
            except SystemExit as stop:
                code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None
                                                                     else 1)
            except Exception as error:  # noqa: BLE001  (reported as the failure)
                out.write(f"{type(error).__name__}: {error}")
                code = 1
    finally:
        sys.argv = old_argv
        # the entry points set variables for the processes they start (cli's
        # HYDRA_FULL_ERROR): this process's later subprocesses must not inherit them
        os.environ.clear()
        os.environ.update(old_environ)
        GlobalHydra.instance().clear()
    return code, out.getvalue()


@contextlib.contextmanager
def conf_dir():
    """Hydra initialised over conf/ (once: composes inside reuse it)."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        yield
        return
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        yield


_COMPOSED: dict[tuple, str | None] = {}


def compose_overrides(config: str, overrides: list[str], tmp: Path) -> None:
    """Compose `config` from conf/ with the overrides (Hydra's own keys included); raises
    what Hydra raises."""
    from hydra import compose
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from cdr.experiment.resolvers import register_resolvers

    register_resolvers()

    parser = OverridesParser.create()
    plain = []
    for text in overrides:
        override = parser.parse_override(text)
        if override.is_sweep_override():
            try:
                first = next(iter(override.sweep_string_iterator()))
            except Exception:  # noqa: BLE001  (interval(...) and tag(...): a sweeper's search space)
                continue
            plain.append(f"{text.split('=', 1)[0]}={first}")
        else:
            plain.append(text)
    key = (config, tuple(plain))
    if key not in _COMPOSED:
        try:
            with conf_dir():
                compose(config, overrides=plain, return_hydra_config=True)
            _COMPOSED[key] = None
        except Exception as error:  # noqa: BLE001  (kept, raised again for every caller)
            _COMPOSED[key] = error
    if _COMPOSED[key] is not None:
        raise _COMPOSED[key]


def check_python(cmd: Command, tmp: Path, helped: dict, compose: bool = True) -> str | None:
    text = re.sub(r"(?<=\s)(\.\.\.|…)(?=\s|$)", "", cmd.text)  # "train.py ... x=1": any options
    words = shlex.split(_placeholders(text, tmp))[1:]
    if not words:
        return "python without a script or module"
    if words[0] == "-m":
        target, module, args = words[1], True, words[2:]
    elif words[0] == "-c":
        return None
    else:
        target, module, args = words[0], False, words[1:]
        if target in EXTERNAL_SCRIPTS:
            return None
        if not (ROOT / target).is_file():
            return f"no script {target} in the repository"
    if (target, module) not in helped:
        helped[(target, module)] = run_help(target, module)
    code, output = helped[(target, module)]
    if code != 0:
        return f"{target} --help exited with {code}: {output[-600:]}"
    if compose and not module and target in HYDRA_SCRIPTS:
        overrides = [a for a in args if a not in ("-m", "--multirun") and not a.startswith("[")]
        if "--help" in overrides or "--cfg" in overrides:
            return None
        try:
            compose_overrides(HYDRA_SCRIPTS[target], overrides, tmp)
        except Exception as error:  # noqa: BLE001  (reported as the failure)
            return f"overrides do not compose with conf/{HYDRA_SCRIPTS[target]}.yaml: " \
                   f"{type(error).__name__}: {str(error).splitlines()[0]}"
    return None


def python_imports(path: Path) -> list[str]:
    """Problems of the import statements of the file's ```python blocks."""
    problems = []
    text = path.read_text()
    for m in FENCE.finditer(text):
        if m.group(2).lower() != "python":
            continue
        line = text.count("\n", 0, m.start(3)) + 1
        try:
            tree = ast.parse(m.group(3))
        except SyntaxError as error:
            problems.append(f"{path.name}:{line}: python block does not parse: {error}")
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [(a.name, None) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [(node.module, a.name) for a in node.names]
            else:
                continue
            for module, attr in names:
                try:
                    imported = importlib.import_module(module)
                    if attr is not None and not hasattr(imported, attr):
                        importlib.import_module(f"{module}.{attr}")
                except Exception as error:  # noqa: BLE001  (reported as the failure)
                    what = module if attr is None else f"{module}.{attr}"
                    problems.append(f"{path.name}:{line + node.lineno - 1}: import {what}: "
                                    f"{type(error).__name__}: {error}")
    return problems


# --- links --------------------------------------------------------------------------------

LINK = re.compile(r"!?\[[^\]]*\]\(([^()\s]+)(?:\s+\"[^\"]*\")?\)")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = FENCE.sub("", path.read_text())
    return {slug(h) for h in re.findall(r"^#{1,6}\s+(.*?)\s*#*$", text, re.M)}


def check_links(path: Path) -> list[str]:
    problems = []
    text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), path.read_text())
    for m in LINK.finditer(text):
        target = m.group(1)
        if re.match(r"[a-z][a-z+.-]*:", target):
            continue  # http:, https:, mailto:
        file_part, _, fragment = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        line = text.count("\n", 0, m.start()) + 1
        if not dest.exists():
            problems.append(f"{path.name}:{line}: {target}: no such file")
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest):
            problems.append(f"{path.name}:{line}: {target}: no heading #{fragment}")
    return problems


# --- the checks ---------------------------------------------------------------------------

def check_docs(files, tmp: Path) -> list[str]:
    """Every problem of the docs' commands and links, one line each."""
    makefile = Makefile(ROOT / "Makefile")
    helped: dict = {}
    problems = []
    found = all_commands(files)
    for cmd in found:  # the --help runs first: each leaves Hydra uninitialised
        if not cmd.text.startswith("make"):
            check_python(cmd, tmp, helped, compose=False)
    with conf_dir():  # then every compose under one initialisation
        for cmd in found:
            if cmd.text.startswith("make"):
                problem = check_make(cmd, makefile, tmp)
            else:
                problem = check_python(cmd, tmp, helped)
            if problem:
                problems.append(f"{cmd}\n    -> {problem}")
    for f in files:
        problems += check_links(f) + python_imports(f)
    return problems


def test_every_command_and_link_in_the_docs_works(tmp_path):
    files = doc_files()
    assert len(all_commands(files)) > 30  # the reader found the commands
    problems = check_docs(files, tmp_path)
    assert not problems, "\n".join(problems)


def test_the_reader_finds_make_variables_and_added_overrides(tmp_path):
    doc = tmp_path / "README.md"
    doc.write_text("Run:\n```bash\nmake reproduce KITTI=/data SPLITS=/s   # the figures\n"
                   "python train.py loss=wkld,mse \\\n  seed=0\n```\n"
                   "Add `fast_path=true aug_views=8` to use the fast path; see `make fig3x`.\n"
                   "[gone](docs/nothing.md) and [fine](#run)\n")
    found = sorted(c.text for c in commands(doc))
    assert found == ["make fig3x", "make reproduce KITTI=/data SPLITS=/s",
                     "python train.py loss=wkld,mse seed=0",
                     "python train.py loss=wkld,mse seed=0 fast_path=true aug_views=8"]
    problems = check_docs([doc], tmp_path)
    assert any("no target 'fig3x'" in p for p in problems)
    assert any("docs/nothing.md: no such file" in p for p in problems)
    # the overrides compose with train.yaml: not a problem
    assert not any("fast_path=true aug_views=8\n" in p for p in problems)


def test_make_passes_only_variables_its_targets_read():
    makefile = Makefile(ROOT / "Makefile")
    assert {"KITTI", "SPLITS", "DETECTIONS", "DISPARITIES", "PROTOCOL", "ARGS",
            "TORCH"} <= makefile.reads("reproduce")
    assert "REAL" in makefile.reads("realism") and "RUN" in makefile.reads("eval-real")
    assert "fast_path" not in makefile.reads("reproduce")
    assert check_make(Command("x", 1, "make reproduce KITTI=/d fast_path=true"), makefile)
    assert check_make(Command("x", 1, 'make fig3b ARGS="loss=nonsense"'), makefile, Path("/tmp"))
    assert not check_make(Command("x", 1, 'make fig3b ARGS="fast_path=true aug_views=8"'),
                          makefile, Path("/tmp"))


def test_a_bad_override_does_not_compose(tmp_path):
    with pytest.raises(Exception, match="nonsense"):
        compose_overrides("train", ["loss=nonsense"], tmp_path)
    compose_overrides("train", ["loss=mse", "hydra.run.dir=/tmp/x"], tmp_path)


def test_readme_is_a_short_front_door():
    readme = (DOCS_ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    first_block = readme[readme.index("```bash"):readme.index("```", readme.index("```bash") + 3)]
    assert "make train" in first_block and "make test" in first_block
    assert "10.3390/s22228846" in readme


def test_docs_index_links_every_page():
    index = (DOCS_ROOT / "docs" / "index.md").read_text()
    linked = {m.split("#")[0] for m in LINK.findall(index)}
    for page in sorted((DOCS_ROOT / "docs").glob("*.md")):
        if page.name != "index.md":
            assert page.name in linked, f"docs/index.md does not link {page.name}"


def test_docs_pages_stay_readable():
    for page in sorted((DOCS_ROOT / "docs").glob("*.md")):
        assert len(page.read_text().splitlines()) <= 420, page.name


def test_docs_document_the_table_schema():
    assert schema_markdown() in (DOCS_ROOT / "docs" / "data.md").read_text()


def test_licence_citation_and_changelog_follow_the_version():
    version = re.search(r'^version = "([^"]+)"$', (ROOT / "pyproject.toml").read_text(),
                        re.M).group(1)
    changelog = (ROOT / "CHANGELOG.md").read_text()
    assert "## [Unreleased]" in changelog
    released = re.findall(r"^## \[(\d+\.\d+\.\d+)\] - (\d{4}-\d{2}-\d{2})$", changelog, re.M)
    assert released and released[0][0] == version
    citation = (ROOT / "CITATION.cff").read_text()
    assert f"version: {version}" in citation and "10.3390/s22228846" in citation
    assert "MIT" in (ROOT / "LICENSE").read_text().splitlines()[0]
    import cdr

    assert cdr.__version__ == version


def test_nothing_outside_the_tests_points_outside_the_repository():
    for path in [ROOT / "Makefile", *(ROOT / "conf").rglob("*.yaml"),
                 *(ROOT / "cdr").rglob("*.py"), *doc_files()]:
        assert "../shared" not in path.read_text(), path


def test_make_targets_and_ci():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z0-9-]+):", makefile, flags=re.M))
    for target in ("help", "train", "test", "tensorboard", "reproduce", "fig3a", "fig3b",
                   "fig3c", "fig4a", "fig4b"):
        assert target in targets, target
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci and "set -e" in ci
