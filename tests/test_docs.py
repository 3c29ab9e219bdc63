"""The documentation: README.md and the MkDocs site under docs/ (mkdocs.yml).

* The site builds with ``mkdocs build --strict``: a broken link or anchor, or a page that is
  neither in ``nav`` nor listed in ``not_in_nav``, fails (mkdocs.yml's ``validation`` section).
  Skipped only when mkdocs is not installed (``pip install -e '.[docs]'``).
* README.md stays the entry page: at most 200 lines, its relative links resolve, its Python
  example runs.
* Every command the docs tell a user to type exists: each ``make TARGET [VAR=value ...]`` and
  ``python -m pkg.mod ...`` at the start of a line in a fenced code block, or at the start of an
  inline code span, of README.md and docs/**/*.md. ``make -n TARGET VARS`` must exit 0 and every
  VAR must be one the Makefile uses; ``python -m pkg.mod --help`` must exit 0 and every ``--flag``
  the docs give must appear in that help (or in the help of the subcommand the line names).
  Not scanned: docs/results/reproduce/ (written by the pipeline's report) and the lab-notes
  archive pages (ARCHIVE below), which quote commands as they were run, under the old names.
* The default-configuration table of docs/environment.md matches ``sumo_bev.config.EnvConfig``.
"""
from __future__ import annotations

import ast
import dataclasses
import os
import re
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"

# Pages that are not scanned for commands (paths relative to the repository root).
GENERATED = ("docs/results/reproduce/",)          # the pipeline's report and its tables: rewritten by every run
ARCHIVE = (                                       # lab notes kept as written: old command names on purpose
    "docs/results/notes.md",
    "docs/results/agents/README.md",
    "docs/results/vae/README.md",
    "docs/results/methods/README.md",
    "docs/results/previous_protocol/README.md",
)
ARCHIVE_DIRS = ()

# Modules the docs already name by their name after the code restructuring (see the code map) that do not
# exist under that name yet. `--help` failing for one of these is an expected failure (xfail), not a pass and
# not a skip; every other module must answer --help. Empty this list once the restructuring is merged.
PENDING_RENAME: set[str] = set()

MAKE_RE = re.compile(r"^make\s+[\w\[]")   # `make TARGET ...` (a bare `make` in prose names nothing)
PY_RE = re.compile(r"^python3? -m [A-Za-z_][\w.]*")


def _doc_files():
    files = [README] + sorted(DOCS.rglob("*.md"))
    out = []
    for f in files:
        rel = f.relative_to(ROOT).as_posix()
        if rel.startswith(GENERATED) or rel in ARCHIVE or rel.startswith(ARCHIVE_DIRS):
            continue
        out.append(f)
    return out


def _code_lines(text: str):
    """Command candidates: lines of fenced code blocks (continuations joined) and inline code spans."""
    out = []
    in_block = False
    pending = ""
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("```"):
            in_block = not in_block
            pending = ""
            continue
        if in_block:
            s = s[2:] if s.startswith("$ ") else s
            if s.endswith("\\"):
                pending += s[:-1] + " "
                continue
            out.append(pending + s)
            pending = ""
        else:
            out.extend(span.strip() for span in re.findall(r"`([^`]+)`", line))
    return out


def _commands():
    """{'make': [(file, line)], 'python': [(file, line)]} of every documented command."""
    found = {"make": [], "python": []}
    for f in _doc_files():
        for line in _code_lines(f.read_text()):
            line = line.replace("\\|", "|")
            if MAKE_RE.match(line):
                found["make"].append((f.relative_to(ROOT).as_posix(), line))
            elif PY_RE.match(line):
                found["python"].append((f.relative_to(ROOT).as_posix(), line))
    return found


def _tokens(line: str):
    try:
        return shlex.split(line, comments=True)
    except ValueError:  # an unbalanced quote in prose: fall back to whitespace
        return line.split("#", 1)[0].split()


COMMANDS = _commands()


def _python_modules():
    """{module: {'lines': [...], 'flags': {flag: [lines]}, 'subcommands': {word}}} from the python -m lines."""
    mods: dict[str, dict] = {}
    for where, line in COMMANDS["python"]:
        toks = _tokens(line)
        mod = toks[2]
        entry = mods.setdefault(mod, {"lines": [], "flags": {}, "subcommands": set()})
        entry["lines"].append(f"{where}: {line}")
        rest = toks[3:]
        if rest and re.fullmatch(r"[a-z][a-z_-]*", rest[0]):
            entry["subcommands"].add(rest[0])
        for t in rest:
            if t.startswith("--") and len(t) > 2:
                entry["flags"].setdefault(t.split("=", 1)[0], []).append(f"{where}: {line}")
    return mods


PY_MODULES = _python_modules()


def _run(cmd, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def helps():
    """``python -m MOD --help`` (and ``MOD SUB --help`` for each subcommand the docs use) for every module, in parallel."""
    jobs = {}
    for mod, e in PY_MODULES.items():
        jobs[(mod, None)] = [sys.executable, "-m", mod, "--help"]
        for sub in e["subcommands"]:
            jobs[(mod, sub)] = [sys.executable, "-m", mod, sub, "--help"]
    with ThreadPoolExecutor(max_workers=4) as pool:
        results = dict(zip(jobs, pool.map(_run, jobs.values())))
    return results


# ---------------------------------------------------------------------------------------------------------


def test_site_builds_strict(tmp_path):
    pytest.importorskip("mkdocs")
    r = _run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-f", str(ROOT / "mkdocs.yml"),
              "-d", str(tmp_path / "site")], timeout=300)
    assert r.returncode == 0, f"mkdocs build --strict failed:\n{r.stdout}\n{r.stderr}"
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "environment" / "index.html").is_file()


def test_readme_is_the_entry_page():
    lines = README.read_text().splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines; move details into docs/ (limit 200)"


def test_readme_links_resolve():
    text = README.read_text()
    bad = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if target.startswith(("http://", "https://", "mailto:", "#")):
            continue
        if not (ROOT / target.split("#", 1)[0]).exists():
            bad.append(target)
    assert not bad, f"README.md links to missing files: {bad}"


def test_readme_example_runs():
    """The gymnasium example of README.md, as written (one short episode at 50 vehicles)."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert blocks, "README.md has no Python example"
    r = _run([sys.executable, "-c", blocks[0]], timeout=180)
    assert r.returncode == 0, f"the README example failed:\n{r.stdout}\n{r.stderr}"


def test_doc_python_blocks_compile():
    bad = []
    for f in [README] + sorted(DOCS.rglob("*.md")):
        for i, block in enumerate(re.findall(r"```python\n(.*?)```", f.read_text(), re.S)):
            try:
                compile(block, f"{f.name}[{i}]", "exec")
            except SyntaxError as e:
                bad.append(f"{f.relative_to(ROOT)} block {i}: {e}")
    assert not bad, "\n".join(bad)


def test_commands_were_found():
    """The extraction itself: the docs do name the commands users type (guards against a parser that finds nothing)."""
    assert len(COMMANDS["make"]) >= 10 and len(PY_MODULES) >= 8, (COMMANDS["make"], sorted(PY_MODULES))
    assert {"demo", "test"} <= {_tokens(l)[1] for _, l in COMMANDS["make"] if len(_tokens(l)) > 1}


@pytest.mark.parametrize("module", sorted(PY_MODULES))
def test_python_module_help(module, helps):
    e = PY_MODULES[module]
    r = helps[(module, None)]
    if r.returncode != 0:
        if module in PENDING_RENAME or module.split(".")[0] in PENDING_RENAME:
            pytest.xfail(f"{module}: pending rename (PENDING_RENAME), not there yet: {r.stderr.strip()[-200:]}")
        pytest.fail(f"python -m {module} --help exited {r.returncode}; documented as:\n  "
                    + "\n  ".join(e["lines"]) + f"\n{r.stderr[-2000:]}")
    text = r.stdout + r.stderr
    for sub in sorted(e["subcommands"]):
        if re.search(rf"[{{,]{re.escape(sub)}[,}}]", text):   # argparse lists subcommands as {a,b,c}
            sr = helps[(module, sub)]
            assert sr.returncode == 0, f"python -m {module} {sub} --help exited {sr.returncode}:\n{sr.stderr[-2000:]}"
            text += sr.stdout
    missing = {flag: lines for flag, lines in e["flags"].items()
               if not re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", text)}
    assert not missing, f"python -m {module}: documented flags not in its --help: " + "; ".join(
        f"{flag} (in {lines[0]})" for flag, lines in sorted(missing.items()))


MAKEFILE = (ROOT / "Makefile").read_text()


MAKE_CASES = sorted(set(COMMANDS["make"]))


@pytest.mark.parametrize("where,line", MAKE_CASES, ids=[f"{w}:{l}" for w, l in MAKE_CASES])
def test_make_command(where, line):
    targets, variables = [], []
    for tok in _tokens(line)[1:]:
        tok = tok.strip("[]")
        if not tok or tok == "..." or tok.startswith("-"):
            continue
        if "=" in tok:
            name = tok.split("=", 1)[0]
            assert re.search(rf"\$\({name}\)|^{name}\s*[:?]?=", MAKEFILE, re.M), \
                f"{where}: `{line}`: the Makefile has no variable {name}"
            variables.append(tok)
        else:
            targets.append(tok)
    r = _run(["make", "-n", "--no-print-directory", *targets, *variables], timeout=60)
    assert r.returncode == 0, f"{where}: `make -n {' '.join(targets + variables)}` exited {r.returncode}:\n{r.stderr}"


def _flat_defaults(obj, prefix=""):
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.name == "render":   # the render window is described in prose, not in the table
            continue
        if dataclasses.is_dataclass(v):
            out.update(_flat_defaults(v, prefix + f.name + "."))
        else:
            out[prefix + f.name] = v
    return out


def test_environment_default_table_matches_envconfig():
    from sumo_bev.config import EnvConfig

    text = (DOCS / "environment.md").read_text().split("## Default configuration", 1)[1]
    documented = {}
    for m in re.finditer(r"^\| `([\w.]+)` \| `([^`]*)` \|", text, re.M):
        documented[m.group(1)] = ast.literal_eval(m.group(2))
    actual = _flat_defaults(EnvConfig())
    assert set(documented) == set(actual), (
        f"fields missing from docs/environment.md: {sorted(set(actual) - set(documented))}; "
        f"documented but not in EnvConfig: {sorted(set(documented) - set(actual))}")
    wrong = {k: (documented[k], actual[k]) for k in actual if documented[k] != actual[k]}
    assert not wrong, f"docs/environment.md defaults (doc, code) differ: {wrong}"
