"""The scene: pdem's TOML input format, parsed and validated into frozen dataclasses.

``load_scene(path or embedded name) -> Scene``; ``parse_scene(text)`` for text in memory.
Everything downstream of parsing works on the resolved :class:`pdem.model.Model`.
"""
from pdem.scene.format import *  # noqa: F401,F403
from pdem.scene.format import __all__  # noqa: F401
