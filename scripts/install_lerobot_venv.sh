#!/usr/bin/env bash
# Builds .venv-lerobot: LeRobot 0.4.4 in its own venv, only to prove that LeRobot loads the datasets
# igbt-teleop writes (tests/test_recording_lerobot.py) and that its own Dynamixel driver runs our
# emulated buses (tests/test_lerobot_driver.py). The product's .venv never gets these pins.
#
# The fast recipe (about 2 minutes here, no multi-GB CUDA download):
#   - torch 2.14.1 + torchvision 0.29.1, the pair this machine keeps on disk for Python 3.11
#     (pip takes them from there; lerobot asks torch<2.11, whose wheels would be downloaded);
#   - lerobot==0.4.4 with --no-deps, then only what lerobot.datasets imports, within lerobot's
#     own bounds (datasets, huggingface-hub, accelerate, av 15, packaging);
#   - torchcodec 1.0.0 (torchvision 0.29 has no video reader left, so LeRobot's "pyav" backend
#     cannot work; torchcodec can), which decodes with the system's FFmpeg shared libraries:
#     Debian's ffmpeg, installed with apt-get when missing;
#   - for lerobot.motors.dynamixel (DynamixelMotorsBus) and lerobot.robots.koch_follower
#     (KochFollower), again only what they import, within lerobot's bounds: pyserial, deepdiff,
#     draccus (robot configs and calibration files), einops (lerobot.processor, which robots import)
#     and lerobot's "dynamixel" extra, dynamixel-sdk <3.9 (our .venv has 4.1, with the Easy SDK);
#   - for the plugin (integrations/lerobot, docs/lerobot.md) and LeRobot's CLIs lerobot-teleoperate and
#     lerobot-record: what their imports reach, within lerobot's bounds (rerun-sdk, opencv-python-headless,
#     gymnasium, imageio, termcolor, jsonlines, diffusers), the plugin's transport at the versions .venv
#     resolves (eclipse-zenoh, msgspec), this checkout with --no-deps (agents.messages owns the wire) and
#     the plugin itself, both editable.
# Rerunning it on a built venv only checks the pins and imports (about 40 s).
# Usage: scripts/install_lerobot_venv.sh [VENV_DIR]   (default .venv-lerobot)
set -euo pipefail
VENV=${1:-.venv-lerobot}
PYTHON=${PYTHON:-python3}
if ! ldconfig -p 2>/dev/null | grep -q 'libavcodec\.so\.'; then
    if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "installing Debian's ffmpeg (shared libraries for torchcodec) with apt-get"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -q >/dev/null
        apt-get install -y -q --no-install-recommends ffmpeg >/dev/null
    else
        echo "FFmpeg's shared libraries are missing: run 'sudo apt-get install ffmpeg' (torchcodec needs them)" >&2
        exit 1
    fi
fi
test -x "$VENV/bin/python" || "$PYTHON" -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install -q --disable-pip-version-check)
if [ "$(uname -m)" = "x86_64" ]; then
    "${PIP[@]}" torch==2.14.1 torchvision==0.29.1
    TORCHCODEC=torchcodec==1.0.0
else  # untested here: the aarch64 CPU pair the machine notes name, inside lerobot's own bounds
    "${PIP[@]}" torch==2.9.1 torchvision==0.24.1
    TORCHCODEC="torchcodec>=0.8,<0.10"
fi
"${PIP[@]}" --no-deps lerobot==0.4.4
"${PIP[@]}" "datasets>=4.0.0,<5.0.0" "huggingface-hub>=0.34.2,<0.36.0" "accelerate>=1.10.0,<2.0.0" \
    "av>=15.0.0,<16.0.0" "packaging>=24.2,<26.0" pandas pyarrow "$TORCHCODEC"
"${PIP[@]}" "pyserial>=3.5,<4.0" "deepdiff>=7.0.1,<9.0.0" "draccus==0.10.0" "einops>=0.8.0,<0.9.0" \
    "dynamixel-sdk>=3.7.31,<3.9.0"
"${PIP[@]}" "rerun-sdk>=0.24.0,<0.27.0" "opencv-python-headless>=4.9.0,<4.13.0" "gymnasium>=1.1.1,<2.0.0" \
    "imageio>=2.34.0,<3.0.0" "termcolor>=2.4.0,<4.0.0" "jsonlines>=4.0.0,<5.0.0" "diffusers>=0.27.2,<0.36.0" \
    "eclipse-zenoh>=1.0,<2" "msgspec>=0.18,<1"
HERE=$(cd "$(dirname "$0")/.." && pwd)
"${PIP[@]}" --no-deps -e "$HERE"
"${PIP[@]}" --no-deps -e "$HERE/integrations/lerobot"
HF_HUB_OFFLINE=1 "$VENV/bin/python" -c \
    "from torchcodec.decoders import VideoDecoder; from lerobot.datasets.lerobot_dataset import LeRobotDataset"
HF_HUB_OFFLINE=1 "$VENV/bin/python" -c \
    "from lerobot.motors.dynamixel import DynamixelMotorsBus; from lerobot.robots.koch_follower import KochFollower"
HF_HUB_OFFLINE=1 "$VENV/bin/python" -c "import lerobot.scripts.lerobot_teleoperate, lerobot.scripts.lerobot_record
from lerobot.robots import RobotConfig
from lerobot.teleoperators import TeleoperatorConfig
from lerobot.utils.import_utils import register_third_party_plugins
register_third_party_plugins()
assert 'igbt_follower' in RobotConfig.get_known_choices() and 'igbt_leader' in TeleoperatorConfig.get_known_choices()"
echo "$VENV ready: lerobot 0.4.4 loads datasets offline, imports its Dynamixel bus and KochFollower, and its CLIs find the igbt plugin (pip's resolver complaints above, that lerobot pins other torch/torchvision/torchcodec versions and packages left out, are expected)"
