"""Shipped rig configs, URDFs and Zenoh config templates: data, installed as the package
``igbt_configs`` so that :mod:`agents.resources` finds them through importlib.resources."""
