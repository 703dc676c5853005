"""The project is self-contained: the code cites only documents in the repository, each cited section exists, and
the configuration reference is the one the configuration classes generate."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SOURCES = [p for p in ROOT.rglob("*.py") if ".venv" not in p.parts and "build" not in p.parts]
CITATION = re.compile(r"(docs/[\w./-]+\.md)((?:\s*§[\dA-Z.]+(?:/§[\dA-Z.]+)*)?)")


def _sections(doc: Path) -> set[str]:
    """Section numbers of a document's headings: '## 3. Time' -> 3, '### 1.8 ...' -> 1.8, '### 1A. ...' -> 1A."""
    out = set()
    for line in doc.read_text().splitlines():
        m = re.match(r"#+ (\d+[A-Z]?(?:\.\d+)*)\.? ", line)
        if m:
            out.add(m.group(1))
    return out


# the workspace's folder beside the repository and its design brief (spelled so that this file does not match)
OUTSIDE = re.compile("shared" + "/" + "|" + "DESIGN" + r"\.md")


def test_no_code_cites_a_path_outside_the_repository():
    bad = [f"{p.relative_to(ROOT)}:{i}" for p in SOURCES
           for i, line in enumerate(p.read_text().splitlines(), 1) if OUTSIDE.search(line)]
    assert not bad, f"citations of files outside the repository: {bad}"


def test_every_cited_document_and_section_exists():
    missing = []
    cited = 0
    for p in SOURCES + list((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]:
        for m in CITATION.finditer(p.read_text()):
            doc = ROOT / m.group(1)
            cited += 1
            if not doc.is_file():
                missing.append(f"{p.relative_to(ROOT)}: {m.group(1)}")
                continue
            for sec in re.findall(r"§([\dA-Z.]+)", m.group(2)):
                sec = sec.rstrip(".")
                if sec not in _sections(doc):
                    missing.append(f"{p.relative_to(ROOT)}: {m.group(1)} §{sec}")
    assert cited > 30, f"only {cited} citations found: the pattern no longer matches the code's citations"
    assert not missing, f"cited documents or sections that do not exist: {missing}"


def test_configuration_reference_is_generated_from_the_configuration_classes():
    from rig.config_doc import BEGIN, END, markdown
    text = (ROOT / "docs" / "configuration.md").read_text()
    block = text[text.index(BEGIN): text.index(END) + len(END)]
    assert block == markdown(), "docs/configuration.md is stale: paste `python -m rig.config_doc` between its markers"
    import re
    rows = [line for line in block.splitlines() if line.startswith("| `")]
    assert len(rows) > 100
    split = [line for line in rows if len(re.findall(r"(?<!\\)\|", line)) != 4]   # key, default, what: 4 bars
    assert not split, f"a table row with more than three columns (a '|' in a comment): {split[:3]}"


def test_every_scenario_key_is_in_the_reference():
    """Every key the shipped scenarios use appears in docs/configuration.md."""
    import tomllib
    text = (ROOT / "docs" / "configuration.md").read_text()
    used = set()

    def walk(table, prefix=""):
        for k, v in table.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    walk(item, f"{prefix}{k}.")
            else:
                used.add(k)
    for path in (ROOT / "rig" / "scenarios").glob("*.toml"):
        walk(tomllib.loads(path.read_text()))
    missing = sorted(k for k in used if f"`{k}`" not in text)
    assert used and not missing, f"scenario keys without an entry in docs/configuration.md: {missing}"
