"""The docs are whole: the CLI reference is the app's own, and every link and file they name
exists."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_the_cli_reference_is_generated_from_the_app(tmp_path):
    out = tmp_path / "cli.md"
    subprocess.run([sys.executable, "-m", "irpo_cli.reference", str(out)], check=True,
                   capture_output=True, cwd=ROOT)
    assert out.read_text() == (ROOT / "docs" / "cli.md").read_text(), (
        "docs/cli.md is stale: python -m irpo_cli.reference docs/cli.md")


def test_the_cli_reference_is_plain_markdown_without_html_entities():
    text = (ROOT / "docs" / "cli.md").read_text()
    assert "--store" in text and "version's" in text
    assert not re.findall(r"&(?:#x?[0-9a-fA-F]+|[a-z]+);", text)


def test_every_relative_link_and_named_doc_exists():
    missing = []
    for doc in DOCS:
        text = doc.read_text()
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
            if not re.match(r"[a-z]+://", target) and not (doc.parent / target).exists():
                missing.append(f"{doc.name}: {target}")
        for named in re.findall(r"`((?:docs|bench|tests|datasets|irpo_data|irpo_train|cli)/"
                                r"[\w./-]+\.(?:md|py|toml|json|txt|png))`", text):
            if not (ROOT / named).exists():
                missing.append(f"{doc.name}: {named}")
    assert not missing, missing


def test_nothing_cites_a_document_the_repository_lacks():
    cited = []
    for path in [*DOCS, *ROOT.glob("*/**/*.py"), *ROOT.glob("datasets/*.toml")]:
        if ".git" in path.parts:
            continue
        if re.search(r"\bDESIGN(\.md)?\b", path.read_text(errors="ignore")):
            cited.append(str(path.relative_to(ROOT)))
    assert cited == [], cited
