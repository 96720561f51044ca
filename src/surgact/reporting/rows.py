"""Which rows a table shows, in which order and with which label: feature groups in the paper's
order (each inferred-context row after its annotated-context one), the paper's model first,
and the paper's numbers only beside the rows the paper has."""

from __future__ import annotations

import dataclasses
from typing import Any

from surgact.experiment.identity import PAPER_MODELS
from surgact.reporting.cells import BASELINE_MODELS, Row, RowKey

BASELINE_MODEL = next(iter(BASELINE_MODELS))  # recognition_hgb: what Table I rows must beat


def rows_for(rows: dict[RowKey, Row], task: str, gestures: str | None) -> dict[str, Row]:
    """Rows of the paper's tables (its 1 s horizon), by feature group and model
    (:func:`short_name`)."""
    return {
        short_name(k): r
        for k, r in rows.items()
        if k.task == task and k.gestures == gestures and k.horizon_s is None
    }


def short_name(key: RowKey) -> str:
    """A row by feature group and model, without its gesture source: ``k14 [prediction]``."""
    return f"{key.features} {key.model_tag}".rstrip()


def paper_row(spec: dict[str, Any], row: Row | None) -> dict[str, Any]:
    """The paper's numbers for ``row``: only where the paper has that row (its task's model on
    real Suturing, LOUO; :attr:`RowKey.in_paper`), else none."""
    if row is None or not row.key.in_paper:
        return {}
    return spec["rows"].get(row.key.features, {})


def features_of(name: str) -> str:
    return name.split(" [", 1)[0]


# ----- inferred context (feature part ci) beside the annotated one (c) -------------------------
INFERRED, ORACLE = "ci", "c"


def oracle_of(name: str) -> str | None:
    """The annotated-context group of an inferred-context one (``k14_ci`` -> ``k14_c``)."""
    parts = name.split("_")
    return "_".join(ORACLE if p == INFERRED else p for p in parts) if INFERRED in parts else None


def without_context(name: str) -> str | None:
    """The group without its (annotated or inferred) context part (``k14_c`` -> ``k14``)."""
    parts = name.split("_")
    rest = [p for p in parts if p not in (ORACLE, INFERRED)]
    return "_".join(rest) if rest and len(rest) < len(parts) else None


def row_label(name: str) -> str:
    """Rows with inferred context say so; ``c`` rows are the annotated (oracle) context. A model
    tag (``k14_ci [recognition, lookahead]``) stays at the end."""
    features, bracket, tag = name.partition(" [")
    label = f"{features} (inferred C)" if oracle_of(features) else features
    return label + (f" [{tag}" if bracket else "")


def beside_oracle(first: list[str], found: list[str]) -> list[str]:
    """``first``, then the other ``found`` rows, each inferred-context row after its oracle row."""
    base = first + [n for n in found if n not in first and oracle_of(n) is None]
    out: list[str] = []
    for name in base:
        out += [name] + [n for n in found if n not in first and oracle_of(n) == name]
    return out + [n for n in found if n not in out]


def paper_order(found: Any, paper_rows: dict[str, Any]) -> list[str]:
    """The paper's rows first (its order), then ours; each inferred-context row (ci) right after
    its annotated-context (oracle) row."""
    return beside_oracle([n for n in paper_rows if n in found], sorted(found))


def model_order(key: RowKey) -> tuple[bool, str, str]:
    """The paper's model first, then the others by name and causality."""
    return (PAPER_MODELS.get(key.task) != key.model, key.model, key.causality or "")


def recognition_order(rows: dict[RowKey, Row], spec: dict[str, Any]) -> list[RowKey]:
    """Recognition rows by feature group in :func:`paper_order`, the paper's model first in each."""
    keys = [k for k in rows if k.task == "recognition"]
    groups = paper_order(dict.fromkeys(k.features for k in keys), spec["rows"])
    return sorted(keys, key=lambda k: (groups.index(k.features), *model_order(k)))


def by_features(found: dict[str, Row], paper_rows: dict[str, Any]) -> list[str]:
    """The :func:`short_name` names of ``found`` in :func:`paper_order` of their feature groups, the
    paper's model first in each."""
    groups = paper_order(dict.fromkeys(features_of(n) for n in found), paper_rows)
    return sorted(found, key=lambda n: (groups.index(features_of(n)), *model_order(found[n].key)))


def baseline_of(rows: dict[RowKey, Row], key: RowKey) -> Row | None:
    """The HGB baseline's row of the same task, features and data (any causality)."""
    for k, row in rows.items():
        if k.model == BASELINE_MODEL and k == dataclasses.replace(
            key, model=k.model, causality=k.causality
        ):
            return row
    return None
