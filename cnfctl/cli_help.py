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


def conf_option(help: str, config: str, key: str, unit: str = "", *decls: str) -> Any:
    """A ``typer.Option`` whose shown default is ``key`` of ``conf/<config>.yaml``."""
    return typer.Option(*decls, help=help, show_default=conf_default(config, key, unit))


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


def train_epilog() -> str:
    """The end of ``cnfctl train --help``: the presets (conf/experiment/, one line each, from the
    first line of each file's header) and the config groups with their options, read from conf/.
    """
    from cnfctl.config import default_choices, group_options, presets

    about = presets()
    first = [n for n in ("paper", "recipe") if n in about]
    lines = ["Presets (conf/experiment/NAME.yaml; `+experiment=NAME`):", ""]
    lines += [f"- {name}: {about[name]}" for name in [*first, *sorted(set(about) - set(first))]]
    lines += [
        "",
        "Config groups (`GROUP=OPTION`; every key, its unit and default in conf/GROUP/):",
        "",
    ]
    for group, chosen in default_choices("train").items():
        options = group_options(group)
        if len(options) > 1:
            options = [f"{o} (default)" if o == chosen else o for o in options]
        if options:
            lines.append(f"- {group}: {', '.join(options)}")
    lines += ["", "Keys: `GROUP.KEY=VALUE`, e.g. flow.layers=0, algo.learning_rate=1e-4, seed=3."]
    return "\n".join(lines)
