"""Shipped web assets (logo, pictures): data, installed as the package ``igbt_web_assets``
so that :mod:`agents.resources` finds them through importlib.resources."""
