"""The numbers README.md and docs/ publish, checked against the result files they come from.

``benchmarks/results/claims.json`` lists them: each claim names the document and the words it prints, and
the result file and the entry there that holds the number (a JSON path, or a CSV row and column), with the
format the document prints it in (a Python format spec: ".3f", ".3g", ".2e"; ``scale`` multiplies first). The test fails when a document no longer prints a claim's words,
when its number is not the file's rounded, or when the file is gone: a table cannot drift from its files
unnoticed. A document's number that is not a claim is not checked; the claims cover the results tables.
"""

from __future__ import annotations

import csv
import json
import math
import os
from typing import Any

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLAIMS = os.path.join(ROOT, "benchmarks", "results", "claims.json")


def _claims() -> list[dict[str, Any]]:
    with open(CLAIMS) as f:
        return json.load(f)


def value_of(claim: dict[str, Any]) -> float:
    """The number a claim's result file holds: at ``path`` in a JSON file (keys and list indices); in a CSV
    file's ``column`` of the row whose ``row_key`` column equals ``row_value`` (the last such row); or in a
    markdown table's ``column`` (0 = the first cell) of the first row whose first cell is ``row_value``, after
    the heading that starts with ``section`` if one is named."""
    path = os.path.join(ROOT, claim["file"])
    if path.endswith(".md"):
        with open(path) as f:
            lines = f.read().splitlines()
        if "section" in claim:
            lines = lines[next(i for i, line in enumerate(lines) if line.lstrip("# ").startswith(claim["section"])):]
        for line in lines:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if line.lstrip().startswith("|") and cells[0] == str(claim["row_value"]):
                return float(cells[int(claim["column"])])
        raise KeyError(f"{claim['file']}: no table row {claim['row_value']!r}")
    if path.endswith(".json"):
        with open(path) as f:
            node: Any = json.load(f)
        for key in claim["path"]:
            node = node[key]
        return float(node)
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if str(r[claim["row_key"]]) == str(claim["row_value"])]
    return float(rows[-1][claim["column"]])


def shown(value: float, spec: str) -> str:
    """``value`` as a document prints it, formatted by ``spec``."""
    return format(value, spec)


def test_the_claims_file_is_well_formed() -> None:
    claims = _claims()
    assert claims, "no claims"
    for c in claims:
        assert {"doc", "text", "file", "format"} <= set(c), c
        assert ("path" in c) != ("column" in c) and (c["file"].endswith(".json") == ("path" in c)), c
        assert c["text"].count("{}") == 1, f"the claim's words hold its number once as {{}}: {c['text']!r}"


@pytest.mark.parametrize("claim", _claims(), ids=lambda c: f"{c['doc']}: {c['text']}"[:80])
def test_a_published_number_is_its_files(claim: dict[str, Any]) -> None:
    value = value_of(claim) * claim.get("scale", 1.0)
    assert math.isfinite(value), claim
    words = claim["text"].format(shown(value, claim["format"]))
    with open(os.path.join(ROOT, claim["doc"])) as f:
        doc = " ".join(f.read().split())  # line breaks and runs of spaces as single spaces
    assert words in doc, f"{claim['doc']} does not print {words!r} (the file {claim['file']} holds {value!r})"
