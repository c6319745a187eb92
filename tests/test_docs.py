"""The docs agree with the repository: README.md, docs/*.md and benchmarks/results/.

File checks only (no particle runs), except one continuum-column calibration of one test (about
10 s) whose freshly written calibration.csv and resolution.csv must have every column explained in
docs/guide.md.
"""

import ast
import csv
import fnmatch
import pathlib
import re
import shlex

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
GUIDE = ROOT / "docs" / "guide.md"
RESULTS = ROOT / "docs" / "results.md"
RECORDS = ROOT / "benchmarks" / "results"
DOCS = [README, *sorted((ROOT / "docs").glob("*.md"))]
# a cited repository path starts with one of these folders (../shared/... lies outside the clone)
TOP = ("benchmarks", "calibration", "docs", "jaxsph", "notebooks", "tests")
PATH = re.compile(r"(?<![\w./<>$-])((?:" + "|".join(TOP) + r")/[\w./*<>#-]*)")
LINK = re.compile(r"\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)

README_LINES, PARAGRAPH_WORDS, CELL_WORDS, RESULT_ROWS = 150, 100, 25, 10
RESULTS_BYTES = 60_000


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def _anchors(path: pathlib.Path) -> set:
    text = FENCE.sub("", path.read_text())
    return {_slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", text, re.M)}


def _cited(doc: pathlib.Path):
    """(repository path relative to ROOT, anchor or None) of every path the doc cites: in links
    (relative to the doc's folder) and anywhere in its text (relative to the repository)."""
    text = doc.read_text()
    out = []
    for target in LINK.findall(text):
        if re.match(r"\w+://", target) or target.startswith("mailto:"):
            continue
        file, _, anchor = target.partition("#")
        path = doc if not file else (doc.parent / file).resolve()
        out.append((path.relative_to(ROOT).as_posix(), anchor or None))
    for m in PATH.finditer(text):
        file, _, anchor = m.group(1).rstrip(".,;:").partition("#")
        out.append((file.rstrip("/") or file, anchor or None))
    return out


def _exists(rel: str) -> bool:
    if any(c in rel for c in "*?["):
        return any(ROOT.glob(rel))
    return (ROOT / rel).exists()


def _all_cited():
    return {(doc.name, rel, anchor) for doc in DOCS for rel, anchor in _cited(doc)}


def test_every_path_the_docs_cite_exists_and_every_anchor_is_a_heading():
    missing = sorted({(d, rel) for d, rel, _ in _all_cited() if not _exists(rel)})
    assert not missing, f"cited but not in the repository: {missing}"
    bad = sorted({(d, rel, a) for d, rel, a in _all_cited()
                  if a and rel.endswith(".md") and a not in _anchors(ROOT / rel)})
    assert not bad, f"links to headings that do not exist: {bad}"


def test_every_record_in_benchmarks_results_is_cited_by_the_docs():
    cited = {rel for _, rel, _ in _all_cited() if rel.startswith("benchmarks/results/")}
    uncited = []
    for entry in sorted(p.name for p in RECORDS.iterdir()):
        rel = f"benchmarks/results/{entry}"
        if not any(c == rel or c.startswith(rel + "/") or fnmatch.fnmatch(rel, c)
                   for c in cited):
            uncited.append(entry)
    assert not uncited, f"records no doc cites (delete them, or cite them): {uncited}"


# record folders whose every file a benchmark reads as data, so that a SOURCE.md there would break
# it; docs/results.md names their command and commit instead
NO_SOURCE_FILE = {"open_channel": "benchmarks/open_channel.py --report json-loads every file"}


def test_every_record_folder_says_what_made_it():
    for folder in sorted(p for p in RECORDS.iterdir() if p.is_dir()):
        if folder.name in NO_SOURCE_FILE:
            assert re.search(rf"benchmarks/results/{folder.name}/.{{0,400}}\b[0-9a-f]{{7}}\b",
                             RESULTS.read_text(), re.S), folder.name
            continue
        source = folder / "SOURCE.md"
        assert source.is_file(), f"{folder.name}/ has no SOURCE.md (command and commit)"
        text = source.read_text()
        assert "command" in text.lower() and re.search(r"\b[0-9a-f]{7,40}\b", text), (
            f"{folder.name}/SOURCE.md must name the command and the commit that made it")


def _paragraphs(text: str):
    """The prose blocks of a markdown text (code fences and tables left out; each list item a
    block of its own)."""
    text = FENCE.sub("", text)
    for block in re.split(r"\n\s*\n", text):
        lines = [ln for ln in block.splitlines() if ln.strip() and not ln.lstrip().startswith("|")]
        item = []
        for ln in lines:
            if re.match(r"\s*([-*]|\d+\.)\s", ln) and item:
                yield " ".join(item)
                item = []
            item.append(ln)
        if item:
            yield " ".join(item)


def _tables(text: str):
    """Each markdown table of the text as a list of rows of cells (the separator row dropped)."""
    tables, rows = [], []
    for ln in FENCE.sub("", text).splitlines() + [""]:
        if ln.lstrip().startswith("|"):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", ln.strip())[1:-1]]
            if not all(re.fullmatch(r":?-{3,}:?", c) for c in cells):
                rows.append(cells)
        elif rows:
            tables.append(rows)
            rows = []
    return tables


def _words(s: str) -> int:
    s = re.sub(r"\]\([^)]*\)", "]", s)  # a link's target is not read
    return len(re.findall(r"[^\s|]+", s))


def test_the_readme_is_short_and_its_paragraphs_and_table_cells_are_too():
    text = README.read_text()
    assert len(text.splitlines()) <= README_LINES
    long = [p[:60] for p in _paragraphs(text) if _words(p) > PARAGRAPH_WORDS]
    assert not long, f"README paragraphs over {PARAGRAPH_WORDS} words: {long}"
    for table in _tables(text):
        for row in table:
            for cell in row:
                assert _words(cell) <= CELL_WORDS, f"README cell over {CELL_WORDS} words: {cell}"
    results = [t for t in _tables(text) if t[0][:2] == ["what", "result"]]
    assert len(results) == 1 and len(results[0]) - 1 <= RESULT_ROWS
    for row in results[0][1:]:
        assert "docs/results.md#" in row[0], f"a results row that links nowhere: {row}"


def test_the_results_page_is_at_most_60_kb_and_names_no_issue_numbers():
    assert RESULTS.stat().st_size <= RESULTS_BYTES
    hits = re.findall(r".{0,30}issue[\s_-]*\d+.{0,10}", RESULTS.read_text(), re.I)
    assert not hits, hits


def _shell_commands(doc: pathlib.Path):
    """The `jaxsph ...` commands of the doc's bash blocks, as argument lists."""
    for lang, body in FENCE.findall(doc.read_text()):
        if lang not in ("bash", "sh", "shell"):
            continue
        for line in body.splitlines():
            line = line.split(" #")[0]
            for part in line.split("&&"):
                words = shlex.split(part)
                if words[:1] == ["jaxsph"]:
                    yield words[1:]


def test_the_example_commands_of_the_readme_and_the_guide_parse():
    from jaxsph import cli

    commands = [c for doc in (README, GUIDE) for c in _shell_commands(doc)]
    assert len(commands) >= 5
    parser = cli.build_parser()
    for argv in commands:
        try:
            parser.parse_args(argv)
        except SystemExit as e:  # argparse's way of refusing
            pytest.fail(f"`jaxsph {' '.join(argv)}` does not parse (exit {e.code})")
    for sub in sorted({c[0] for c in commands}):
        with pytest.raises(SystemExit) as e:
            cli.main([sub, "--help"])
        assert e.value.code == 0


def test_the_readme_python_example_names_what_jaxsph_has():
    import importlib

    blocks = [body for lang, body in FENCE.findall(README.read_text()) if lang == "python"]
    assert blocks
    for body in blocks:
        tree = ast.parse(body)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module.startswith("jaxsph"):
                mod = importlib.import_module(node.module)
                for alias in node.names:
                    assert hasattr(mod, alias.name), f"{node.module}.{alias.name}"
            if isinstance(node, ast.Attribute):
                chain, n = [], node
                while isinstance(n, ast.Attribute):
                    chain.insert(0, n.attr)
                    n = n.value
                if not (isinstance(n, ast.Name) and n.id == "jaxsph"):
                    continue  # (attributes of results, e.g. result.tangent.state)
                obj, name = importlib.import_module("jaxsph"), "jaxsph"
                for attr in chain:
                    name = f"{name}.{attr}"
                    if not hasattr(obj, attr):
                        obj = importlib.import_module(name)  # a submodule not imported yet
                    else:
                        obj = getattr(obj, attr)


def _header(path) -> list:
    with open(path, newline="") as f:
        return next(csv.reader(f))


def _explained(columns, where):
    guide = GUIDE.read_text()
    missing = [c for c in columns if f"`{c}`" not in guide]
    assert not missing, f"columns of {where} that docs/guide.md does not explain: {missing}"


def test_every_column_of_a_fresh_calibration_csv_and_resolution_csv_is_in_the_guide(tmp_path):
    from jaxsph.cli import main

    out = tmp_path / "cal"
    assert main(["calibrate", "--tests", "S004H40", "--model", "continuum", "--out", str(out),
                 "--quiet"]) == 0
    _explained(_header(out / "calibration.csv"), "a fresh calibration.csv")
    _explained(_header(out / "resolution.csv"), "a fresh resolution.csv")


def test_every_column_of_the_recorded_2d_calibrations_is_in_the_guide():
    # the 2D, gradient and resolution columns, as the recorded 2D calibrations wrote them (a
    # fresh 2D calibration takes minutes)
    for name in ("calibration.csv", "resolution.csv"):
        paths = sorted(RECORDS.glob(f"*/{name}"))
        assert paths
        for path in paths:
            _explained(_header(path), path.relative_to(ROOT).as_posix())
