"""``parse_scene(text)``: TOML text -> validated :class:`~pdem.scene.types.Scene`, section by
section (parse_physics, parse_bodies, parse_run), in an order that lets later sections be
checked against earlier ones (materials before the bodies that name them, the domain before
the regions inside it)."""
from __future__ import annotations

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from pdem.scene.overrides import apply_overrides
from pdem.scene.parse_bodies import _check_pairs, _parse_inlets, _parse_particles, _parse_walls
from pdem.scene.parse_physics import (_parse_contact, _parse_domain, _parse_interactions,
                                      _parse_materials, _parse_simulation,
                                      check_walton_braun_restitution)
from pdem.scene.parse_run import _parse_optional_sections, _parse_output
from pdem.scene.reader import _Reader
from pdem.scene.types import Scene, SceneError

_TOP_KEYS = ("simulation", "domain", "contact", "materials", "interactions", "walls",
             "particles", "output", "neighbor", "decomposition", "stability", "inlets")


def _description(text: str) -> str:
    """The scene's one-line description: its first line, if that is a ``#`` comment."""
    first = text.lstrip("\ufeff").split("\n", 1)[0].strip()
    return first.lstrip("#").strip() if first.startswith("#") else ""


def parse_scene(text: str, source: str = "<string>", name: str = "scene",
                overrides=(), stage: bool = False) -> Scene:
    """Parse and validate scene TOML ``text``; ``source`` is what error messages name.

    ``stage``: the scene starts from a checkpoint's particles (pdem.engine.stages), so it may
    have neither ``[[particles]]`` nor ``[[inlets]]``.

    ``overrides``: ``"KEY=VALUE"`` strings applied to the document before it is validated
    (:func:`pdem.scene.overrides.apply_overrides`); an error in the changed scene says so."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"{source}: invalid TOML: {err}") from None
    overrides = tuple(overrides)
    if not overrides:
        return _parse_doc(doc, text, source, name, (), stage)
    doc = apply_overrides(doc, overrides, source)
    try:
        return _parse_doc(doc, text, source, name, overrides, stage)
    except SceneError as err:
        raise SceneError(f"{err} (in the scene as changed by --set "
                         + ", --set ".join(overrides) + ")") from None


def _parse_doc(doc: dict, text: str, source: str, name: str, overrides: tuple,
               stage: bool = False) -> Scene:
    r = _Reader(source)
    r.check_keys(doc, "", _TOP_KEYS)
    simulation = _parse_simulation(r, doc)
    domain = _parse_domain(r, doc)
    contact = _parse_contact(r, doc)
    materials = _parse_materials(r, doc)
    names = tuple(m.name for m in materials)
    interactions = _parse_interactions(r, doc, names)
    check_walton_braun_restitution(r, contact, interactions)
    walls = _parse_walls(r, doc, names, domain)
    inlets = _parse_inlets(r, doc, names, domain)
    particles = _parse_particles(r, doc, names, domain, required=not inlets and not stage)
    _check_pairs(r, interactions, walls, particles, inlets)
    output = _parse_output(r, doc)
    neighbor, decomposition, stability = _parse_optional_sections(r, doc)
    return Scene(name=name, source=source, simulation=simulation, domain=domain,
                 contact=contact, materials=materials, interactions=interactions, walls=walls,
                 particles=particles, output=output, neighbor=neighbor,
                 decomposition=decomposition, stability=stability,
                 description=_description(text), inlets=inlets, overrides=overrides)
