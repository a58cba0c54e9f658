"""One registry primitive: a name -> factory mapping that says what it holds.

Every set of named choices in ugna is a `Registry`: paradigms (`ugna.synthesis.paradigms`),
data organisations (`ugna.synthesis.organisation`), selection modes
(`ugna.synthesis.selection`), dataset formats (`ugna.data.importers`), VPR networks
(`ugna.vpr.aggregators`), the UE's uncertainty methods (`ugna.ue.loss`) and the renderers
(`ugna.render.renderers`: a registry of the installed ``ugna.renderers`` entry points, so that
plug-ins are found). The CLI's choice lists and the configs'
validation read the registry, so a name is written down once, where its factory is defined.
A registry is a dict (tests may replace an entry); `lookup` is the lookup users see.
"""
from __future__ import annotations

from typing import Any, Callable, Iterable

from ugna.errors import UgnaError


class Registry(dict):
    """name -> factory (a class, a module or a function), with `kind` for messages."""

    def __init__(self, kind: str, items: Iterable[tuple[str, Any]] = ()):
        super().__init__(items)
        self.kind = kind

    @classmethod
    def of(cls, kind: str, *objects: Any) -> "Registry":
        """A registry of objects that carry their own ``name``."""
        return cls(kind, ((obj.name, obj) for obj in objects))

    def register(self, name: str) -> Callable[[Any], Any]:
        """Decorator: ``@REGISTRY.register("name")`` adds the decorated object."""
        def add(obj: Any) -> Any:
            if name in self:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self[name] = obj
            return obj
        return add

    @classmethod
    def from_entry_points(cls, kind: str, group: str) -> "Registry":
        """A registry of the installed entry points of `group` (name -> `EntryPoint`, not
        loaded: `lookup(name).load()` imports the one asked for), sorted by name."""
        from importlib.metadata import entry_points

        return cls(kind, sorted((ep.name, ep) for ep in entry_points(group=group)))

    def names(self) -> list[str]:
        return list(self)

    def lookup(self, name: str) -> Any:
        """The factory registered as `name`; an unknown name lists the known ones."""
        if name not in self:
            raise UgnaError(f"unknown {self.kind} {name!r}; known: {', '.join(self)}")
        return self[name]

    def check(self, name: str, what: str, extra: tuple[str, ...] = ()) -> None:
        """`UgnaError` naming the option `what` unless `name` is registered (or in `extra`)."""
        if name not in self and name not in extra:
            raise UgnaError(f"{what} must be one of {', '.join((*extra, *self))}, got {name!r}")


class LazyChoices:
    """An argparse ``choices`` that reads a registry only when a value is checked or the
    choices are listed (`loader` imports the registry's module: building the parser of every
    command must not import what one command needs). Give the argument a ``metavar``."""

    def __init__(self, loader: Callable[[], Iterable[str]]):
        self._loader = loader

    def _names(self) -> list[str]:
        return list(self._loader())

    def __iter__(self):
        return iter(self._names())

    def __contains__(self, value: object) -> bool:
        return value in self._names()

    def __len__(self) -> int:
        return len(self._names())
