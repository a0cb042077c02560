"""Embedded scenes (``pdem/scene/embedded/NAME.toml``) and loading a scene from a file or an
embedded name; :func:`source_text`, the TOML text a scene was read from."""
from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from pdem.scene.overrides import apply_overrides
from pdem.scene.parse import _description, parse_scene
from pdem.scene.writer import dump_toml
from pdem.scene.types import Scene, SceneError


def _scene_dir():
    return resources.files("pdem.scene.embedded")


def _embedded_names() -> list:
    return sorted(p.name[:-5] for p in _scene_dir().iterdir()
                  if p.name.endswith(".toml") and p.is_file())


def list_embedded_scenes() -> list:
    """``[(name, description), ...]`` of the embedded scenes, sorted by name.

    The description is the scene file's first line when it is a ``# ...`` comment.
    """
    return [(n, _description(embedded_scene_text(n))) for n in _embedded_names()]


def embedded_scene_text(name: str) -> str:
    """The TOML text of embedded scene ``name`` (``pdem/scene/embedded/NAME.toml``)."""
    names = _embedded_names()
    if name not in names:
        raise SceneError(f"<embedded {name}>: no embedded scene of that name; embedded scenes: "
                         + ", ".join(names))
    return (_scene_dir() / f"{name}.toml").read_text(encoding="utf-8")


def read_scene_source(source) -> tuple:
    """``(text, label, name)`` of a scene TOML file path or an embedded scene name: its text,
    the source label errors name (the path, or ``<embedded NAME>``) and the scene name; a
    missing or unreadable source is a :class:`SceneError`."""
    source = os.fspath(source)
    path = Path(source)
    if path.is_file():
        try:
            return path.read_text(encoding="utf-8"), source, path.stem
        except (OSError, UnicodeDecodeError) as err:
            raise SceneError(f"{source}: cannot read scene file: {err}") from None
    if path.exists():
        raise SceneError(f"{source}: not a file; give a scene TOML file or an embedded scene name")
    names = _embedded_names()
    if source in names:
        return embedded_scene_text(source), f"<embedded {source}>", source
    raise SceneError(f"{source}: no such scene file, and no embedded scene of that name; "
                     "embedded scenes: " + ", ".join(names))


def load_scene(source: str, overrides=(), stage: bool = False) -> Scene:
    """Load and validate a scene from a TOML file path or an embedded scene name, with the
    ``"KEY=VALUE"`` ``overrides`` (``--set``) applied before validation; ``stage``: see
    :func:`pdem.scene.parse.parse_scene`."""
    text, label, name = read_scene_source(source)
    return parse_scene(text, source=label, name=name, overrides=overrides, stage=stage)


def source_text(scene: Scene) -> str:
    """The TOML text a scene was read from (the file, or the embedded scene); "" if unknown.

    For a scene read with ``overrides`` (``--set``), the text of the changed document
    (:func:`pdem.scene.writer.dump_toml`), headed by the description and the ``--set`` items
    as comments: parsed without overrides, it gives the same scene."""
    src = str(scene.source)
    try:
        if src.startswith("<embedded ") and src.endswith(">"):
            text = embedded_scene_text(src[len("<embedded "):-1])
        else:
            text = Path(src).read_text(encoding="utf-8")
    except Exception:  # noqa: BLE001 - a scene parsed from a string, a file gone since
        return ""
    if not scene.overrides:
        return text
    doc = apply_overrides(tomllib.loads(text), scene.overrides, src)
    head = [f"# {scene.description}"] if scene.description else []
    head += [f"# {src} with --set {item}" for item in scene.overrides]
    return "\n".join(head) + "\n" + dump_toml(doc)
