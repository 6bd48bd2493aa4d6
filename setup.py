"""The one C extension of igbt-teleop; everything else is configured in pyproject.toml.

agents/sim/_physics_core.c is the emulator's compiled physics core: plain C on the CPython API (no
numpy headers), built by pip with the C compiler present, editable installs included. It is optional:
without a compiler the install still succeeds and agents/sim/physics.py runs the numpy reference with
a warning. ``-ffp-contract=off``: no fused multiply-add, so the core computes exactly what the numpy
reference computes (tests/test_sim_physics_core.py).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "agents.sim._physics_core",
            sources=["agents/sim/_physics_core.c"],
            extra_compile_args=["-ffp-contract=off"],
            optional=True,
        )
    ]
)
