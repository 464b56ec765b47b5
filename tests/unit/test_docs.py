"""The repository documents itself: docs/configuration.md is the reference generated from the
schemas, every plugin parameter is in it, and every relative link of the README and docs/ resolves."""

import re
from pathlib import Path

from hil_runtime import docs, registry
from hil_runtime.params import describe

REPO = Path(__file__).resolve().parents[2]
REFERENCE = REPO / "docs" / "configuration.md"
LINK = re.compile(r"\]\(([^)#\s]+)(#[^)]*)?\)")


def test_config_reference_is_current():
    text = REFERENCE.read_text()
    assert docs.START in text and docs.END in text
    assert docs.splice(text) == text, "run: python -m hil_runtime.docs --write"


def test_every_plugin_parameter_is_documented_in_the_reference():
    text = REFERENCE.read_text()
    from hil_runtime import rigs

    for kind in ("observer", "controller", "plant"):
        for rig, name in registry.every_plugin(kind):
            cls = registry.resolve(kind, name, rigs.get(rig) if rig else None)
            for key, *_rest, doc in describe(cls.Params):
                assert doc, f"{kind} {name}: {key} has no doc"
                assert f"`{key}`" in text, f"{kind} {name}: {key} missing from docs/configuration.md"


def test_every_reference_row_has_its_five_cells():
    """A ``|`` inside a description (``|s|``) is escaped: a row with more cells breaks the table."""
    bad = [line[:80] for line in REFERENCE.read_text().splitlines()
           if line.startswith("| `") and len(re.findall(r"(?<!\\)\|", line)) != 6]
    assert bad == []


def test_every_relative_link_resolves():
    pages = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    broken = []
    for page in pages:
        for m in LINK.finditer(page.read_text()):
            target = m.group(1)
            if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                continue
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(REPO)}: {target}")
    assert broken == []


def test_the_readme_is_a_front_door():
    """What, for whom, status per rig, the two set-up commands, links; reference material in docs/."""
    text = (REPO / "README.md").read_text()
    assert "python3 -m venv .venv && .venv/bin/pip install -e . && .venv/bin/hil-runtime demo" in text
    assert "bash tools/test.sh" in text and "bash tools/test.sh" in (REPO / ".ci" / "run").read_text()
    assert "| rig | seed | actuator | status |" in text
    assert docs.START not in text  # the generated reference lives in docs/configuration.md
    assert len(text) < 20_000
