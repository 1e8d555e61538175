"""How the `cnfctl` help reads: flags without a ``<bool>`` type, plain usage lines, and the
defaults of options shown from conf/ (not repeated in code)."""

from __future__ import annotations

import functools
from typing import Any

import typer


def plain_help() -> None:
    """Typer's help as click writes it: a flag shows no ``<bool>`` type (``--dry-run``,
    ``--mlflow/--no-mlflow``: their names say it), and a required argument reads ``RUN`` in the
    usage line, not ``{RUN}`` (recent Typer releases write both; tests/test_help.py checks)."""
    from typer import core

    if getattr(core.TyperOption, "_cnfctl_plain", False):
        return
    typed = core.TyperOption.display_type_rich

    def display_type_rich(self: Any, ctx: Any) -> str | None:
        return None if self.is_flag else typed(self, ctx)

    def usage_name(self: Any) -> str:
        name = self.display_name_raw if self.required else f"[{self.display_name_raw}]"
        return name + ("..." if self.nargs != 1 else "")

    core.TyperOption.display_type_rich = display_type_rich
    if hasattr(core.TyperArgument, "_usage_display_name"):
        core.TyperArgument._usage_display_name = usage_name
    core.TyperOption._cnfctl_plain = True


@functools.cache
def _conf(config: str) -> dict[str, Any]:
    from cnfctl.config import load_defaults

    return load_defaults(config)


def conf_default(config: str, key: str, unit: str = "") -> str:
    """The help's ``[default: …]`` of an option whose default is ``key`` of
    ``conf/<config>.yaml`` (read from there, not repeated here); the file's name if it cannot
    be read (a damaged conf/ is reported when a command composes it).

    >>> conf_default("play", "episodes")
    '1 in conf/play.yaml'
    """
    try:
        value: Any = _conf(config)
        for part in key.split("."):
            value = value[part]
    except Exception:  # noqa: BLE001 - help must render whatever conf/ holds
        return f"conf/{config}.yaml"
    return f"{value}{unit} in conf/{config}.yaml"


def schema_help(config: str, key: str) -> tuple[str, str]:
    """The help text and unit of the schema field that ``key`` of ``conf/<config>.yaml`` fills
    (:func:`cnfctl.schema.fields.help_of`; ``config`` a primary config of
    :data:`cnfctl.schema.PRIMARY_SCHEMAS`, or ``env/dual_arm``).

    >>> schema_help("pointmass", "mass")
    ('Mass of every agent.', 'kg')
    """
    from cnfctl.schema import PRIMARY_SCHEMAS, EnvSettings
    from cnfctl.schema.fields import help_of

    schema = EnvSettings if config == "env/dual_arm" else PRIMARY_SCHEMAS[config]
    return help_of(schema, key)


def conf_option(config: str, key: str, *decls: str) -> Any:
    """A ``typer.Option`` for ``key`` of ``conf/<config>.yaml``: its help text and unit from the
    schema field (:func:`schema_help`), its shown default from conf/ (:func:`conf_default`).

    >>> conf_option("pointmass", "mass").help
    'Mass of every agent \\\\[kg].'
    """
    text, unit = schema_help(config, key)
    if unit:
        text = f"{text.rstrip('.')} \\[{unit}]" + ("." if text.endswith(".") else "")
    shown = conf_default(config, key, f" {unit}" if unit else "")
    return typer.Option(*decls, help=text, show_default=shown)


def unwrap(doc: str | None) -> str | None:
    r"""A docstring with the lines of each paragraph joined, so that the help re-wraps it to the
    terminal's width (Rich keeps single line breaks: a docstring's own wrapping comes out
    ragged). Paragraphs stay apart.

    >>> unwrap("One\n    two.\n\n    Three\n    four.")
    'One two.\n\nThree four.'
    """
    if doc is None:
        return None
    import inspect

    paragraphs = inspect.cleandoc(doc).split("\n\n")
    return "\n\n".join(" ".join(line.strip() for line in p.splitlines()) for p in paragraphs)


#: What each config group of conf/train.yaml sets, and where its keys are documented.
GROUPS = {
    "policy": ("the policy: CNF-TI, CNF-N or the NN baseline", "docs/learning.md"),
    "algo": ("the learner: PPO, ARS or CMA-ES, its hyperparameters", "docs/learning.md"),
    "exploration": ("PPO's exploration noise: per step, or held per episode", "docs/learning.md"),
    "flow": ("the flow φ of the CNF policies: depth, width, start", "docs/method.md"),
    "controller": ("the CNF controllers' consensus gains and damping", "docs/method.md"),
    "env": ("the dual-arm peg-in-hole environment", "docs/environment.md"),
    "train": ("the training loop: budget, evaluations, held-out starts", "docs/learning.md"),
    "tracking": ("the MLflow store and where artifacts go", "docs/experiments.md"),
    "launcher": ("where a sweep runs: serially, in processes, on Slurm", "docs/experiments.md"),
    "tuned": ("the settings `cnfctl tune` found", "docs/experiments.md"),
}


def group_line(group: str, chosen: str | None) -> str:
    """One line of ``cnfctl train --help`` on a config group: what it sets, its options (the
    default marked where there are several), where its keys are documented.

    >>> group_line("launcher", "serial")[:60]
    '- launcher: where a sweep runs: serially, in processes, on S'
    """
    from cnfctl.config import group_options

    what, doc = GROUPS.get(group, ("", ""))
    options = group_options(group)
    if len(options) > 1:
        options = [f"{o} (default)" if o == chosen else o for o in options]
    return f"- {group}: " + "; ".join(p for p in (what, ", ".join(options), doc) if p)


def train_epilog() -> str:
    """The end of ``cnfctl train --help``: the presets (conf/experiment/, one line each, from the
    first line of each file's header) and the config groups (one line each: :func:`group_line`),
    read from conf/, and where the keys are documented.
    """
    from cnfctl.config import default_choices, presets

    about = presets()
    first = [n for n in ("paper", "recipe") if n in about]
    lines = ["Presets (conf/experiment/NAME.yaml; `+experiment=NAME`):", ""]
    lines += [f"- {name}: {about[name]}" for name in [*first, *sorted(set(about) - set(first))]]
    lines += [
        "",
        "Config groups (`GROUP=OPTION`; every key, its unit and default in "
        "conf/GROUP/OPTION.yaml, explained in the docs/ page named):",
        "",
    ]
    lines += [group_line(g, c) for g, c in default_choices("train").items()]
    lines += [
        "",
        "Keys: `GROUP.KEY=VALUE`, e.g. flow.layers=0, algo.learning_rate=1e-4; the top-level "
        "ones (seed, presets) in conf/train.yaml.",
    ]
    return "\n".join(lines)
