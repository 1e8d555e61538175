"""The colours of the figures: one colour per policy, the same in every figure (the study's
learning curves, ``cnfctl report``, a run's ``learning_curve.png``).

A curve's name (:func:`cnfctl.experiments.figures.run_label`, e.g. ``CNF-TI (ARS, axis
scale)``) is a policy name and notes in brackets. The policy name picks the colour; a variant
of the plain configuration (notes beyond the learner and ``tuned``: ``axis scale``,
``exploration=gains``, ...) gets a darker shade of it, so that CNF-TI stays blue wherever it is.

>>> colour("CNF-TI (ARS)") == colour("CNF-TI (PPO)") == POLICY_COLOURS["CNF-TI"]
True
>>> colour("CNF-TI (ARS, axis scale)") != colour("CNF-TI (ARS)")
True
>>> colour("NN (PPO, tuned)") == POLICY_COLOURS["NN"]
True
"""

from __future__ import annotations

#: Colour of each policy name (the tab10 colours, colour-blind safe in this order).
POLICY_COLOURS = {
    "CNF-TI": "#1f77b4",
    "CNF-N": "#ff7f0e",
    "NN": "#2ca02c",
    "linear consensus": "#7f7f7f",
    "diagonal flow": "#9467bd",
}
#: Colours of names not above, in turn.
OTHER_COLOURS = ("#8c564b", "#e377c2", "#bcbd22", "#17becf", "#d62728")
#: Notes that do not make a variant: the learner and whether the settings were tuned.
PLAIN_NOTES = {"PPO", "ARS", "CMA", "tuned"}


def split_label(label: str) -> tuple[str, list[str]]:
    """``(policy name, notes)`` of a curve name.

    >>> split_label("CNF-TI (ARS, axis scale)")
    ('CNF-TI', ['ARS', 'axis scale'])
    """
    name, _, rest = label.partition(" (")
    notes = [n.strip() for n in rest.rstrip(")").split(",") if n.strip()]
    return name, notes


def shade(hex_colour: str, factor: float) -> str:
    """``hex_colour`` darkened towards black by ``factor`` (0: unchanged, 1: black).

    >>> shade("#ffffff", 0.5)
    '#808080'
    """
    rgb = [int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)]
    return "#" + "".join(f"{round(c * (1 - factor)):02x}" for c in rgb)


def colour(label: str) -> str:
    """The colour of the curve named ``label`` (a variant: its policy's colour, darker)."""
    name, notes = split_label(label)
    base = POLICY_COLOURS.get(name)
    if base is None:
        base = OTHER_COLOURS[sum(map(ord, name)) % len(OTHER_COLOURS)]
    variant = [n for n in notes if n not in PLAIN_NOTES]
    return shade(base, 0.45) if variant else base
