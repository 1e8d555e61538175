"""The names and colours of the figures: one table of display names (:data:`DISPLAY_NAMES`)
and one colour per display name, the same in every figure (the study's learning curves, the
levers' curves, ``cnfctl report``, a run's ``learning_curve.png``, the time-to-insert plot).

A curve's name is a display name and, where a figure shows one policy more than once, notes in
brackets (``CNF-TI (ARS)``, ``CNF-TI (from K = diag(1000, 1000, 50))``). The display name alone
picks the colour: CNF-TI is the same blue wherever it is, its variants told apart by line style
and marker.

>>> colour("CNF-TI (ARS)") == colour("CNF-TI (PPO, exploration=gains)") == colour("CNF-TI")
True
>>> display_name("cnf_ti"), display_name("linear_best"), display_name("mlp")
('CNF-TI', 'hand-set linear consensus', 'NN')
>>> is_display_label("CNF-N (split (y | x, z))"), is_display_label("cnf_ti_ars")
(True, False)
"""

from __future__ import annotations

#: The one table of display names: code name (``policy.kind``, a reference controller of
#: conf/references.yaml, or what a flow with ``flow.layers=0`` is) -> the name every figure
#: and table shows.
DISPLAY_NAMES = {
    "cnf_ti": "CNF-TI",
    "cnf_n": "CNF-N",
    "mlp": "NN",
    "nn": "NN",
    "linear": "linear consensus",
    "diagonal": "diagonal flow",
    "scripted": "scripted inserter",
    "linear_best": "hand-set linear consensus",
}
#: Colour of each display name (the tab10 colours, colour-blind safe in this order).
POLICY_COLOURS = {
    "CNF-TI": "#1f77b4",
    "CNF-N": "#ff7f0e",
    "NN": "#2ca02c",
    "linear consensus": "#7f7f7f",
    "diagonal flow": "#9467bd",
    "scripted inserter": "#d62728",
    "hand-set linear consensus": "#8c564b",
}
#: Colours of names not above, in turn.
OTHER_COLOURS = ("#e377c2", "#bcbd22", "#17becf")


def display_name(code: str) -> str:
    """The display name of a code name (:data:`DISPLAY_NAMES`; an unknown one unchanged)."""
    return DISPLAY_NAMES.get(code, code)


def split_label(label: str) -> tuple[str, list[str]]:
    """``(display name, notes)`` of a curve name: the notes are what the outer brackets hold,
    split at top-level commas.

    >>> split_label("CNF-TI (ARS, axis scale)")
    ('CNF-TI', ['ARS', 'axis scale'])
    >>> split_label("CNF-N (split (y | x, z))")
    ('CNF-N', ['split (y | x, z)'])
    """
    name, _, rest = label.partition(" (")
    notes, depth, part = [], 0, ""
    for ch in rest[:-1] if rest.endswith(")") else rest:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth == 0:
            notes.append(part.strip())
            part = ""
        else:
            part += ch
    return name, [n for n in [*notes, part.strip()] if n]


def is_display_label(label: str) -> bool:
    """Whether a curve name starts with a name of :data:`DISPLAY_NAMES` (what the figure tests
    check every legend entry against)."""
    return split_label(label)[0] in set(DISPLAY_NAMES.values())


def colour(label: str) -> str:
    """The colour of the curve named ``label``: its display name's."""
    name = split_label(label)[0]
    base = POLICY_COLOURS.get(name)
    return base if base is not None else OTHER_COLOURS[sum(map(ord, name)) % len(OTHER_COLOURS)]
