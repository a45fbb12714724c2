"""`needle-ompl scene NAME`: sub-commands for scene generators registered as plugins.

Every entry point of the group ``needle_ompl.scenes`` whose name is not one of ``scene``'s
own sub-commands becomes one. Contract of a generator: a callable returning a
:class:`needle_ompl.scene.Scene`, its keyword parameters the options: a parameter ``p_q``
annotated ``int``, ``float`` or ``str`` is ``--p-q`` of that type, required when it has no
default; parameters of other types must have defaults and keep them. The first line of its
docstring is the sub-command's help. It raises :class:`needle_ompl.errors.InputError` naming
the option for a bad value. ``--out SCENE.yaml`` is added; the scene is saved there.
"""

from __future__ import annotations

import argparse
import inspect
import typing
from collections.abc import Callable
from typing import Any

from .. import plugins
from ..errors import InputError

OPTION_TYPES = (int, float, str)


def add_plugin_generators(sub: argparse._SubParsersAction, taken: set[str]) -> None:
    """A sub-parser per registered generator not named in ``taken``."""
    for name in plugins.names("scenes"):
        if name in taken:
            continue
        generator = plugins.load("scenes", name)
        doc = (inspect.getdoc(generator) or f"scene plugin {name}").splitlines()[0]
        parser = sub.add_parser(name, help=f"{doc} (plugin)", description=doc)
        options = []
        hints = typing.get_type_hints(generator)
        for p in inspect.signature(generator).parameters.values():
            kind = hints.get(p.name)
            if kind not in OPTION_TYPES:
                if p.default is inspect.Parameter.empty:
                    raise InputError("needle_ompl.scenes", name, f"parameter {p.name!r} has no default "
                                     "and is not an int, float or str option")
                continue
            flag = "--" + p.name.replace("_", "-")
            required = p.default is inspect.Parameter.empty
            parser.add_argument(flag, dest=f"plugin_{p.name}", type=kind, required=required,
                                default=None if required else p.default, metavar=kind.__name__.upper(),
                                help=None if required else f"default {p.default}")
            options.append(p.name)
        parser.add_argument("--out", required=True, metavar="SCENE.yaml")
        parser.set_defaults(make=_maker(generator, options))


def _maker(generator: Callable[..., Any], options: list[str]) -> Callable[[argparse.Namespace], Any]:
    def make(args: argparse.Namespace) -> Any:
        return generator(**{o: getattr(args, f"plugin_{o}") for o in options})

    return make
