"""Embedded scene files (``NAME.toml``), read through :func:`pdem.scene.load_scene`."""
