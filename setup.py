"""The C extensions of igbt-teleop; everything else is configured in pyproject.toml.

agents/dynamixel/_wire_core.c is the Protocol 2.0 CRC-16 of the bus driver and the emulator, with
agents/dynamixel/crc.py as its reference and fallback (the same optional build as below).

agents/sim/_physics_core.c is the emulator's compiled physics core: plain C on the CPython API (no
numpy headers), built by pip with the C compiler present, editable installs included. It is optional:
without a compiler the install still succeeds and agents/sim/physics.py runs the numpy reference with
a warning. ``-ffp-contract=off``: no fused multiply-add, so the core computes exactly what the numpy
reference computes (tests/test_sim_physics_core.py).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension("agents.dynamixel._wire_core", sources=["agents/dynamixel/_wire_core.c"], optional=True),
        Extension(
            "agents.sim._physics_core",
            sources=["agents/sim/_physics_core.c"],
            extra_compile_args=["-ffp-contract=off"],
            optional=True,
        ),
    ]
)
