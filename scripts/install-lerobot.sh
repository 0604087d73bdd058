#!/usr/bin/env bash
# Install the optional `lerobot` extra (policies/lerobot_policy.py: LeRobot ACT / Diffusion / pi0 checkpoints, offline).
#
# LeRobot 0.4.4 (and 0.3.x-0.4.3) declares torch<2.11, torchvision<0.26, diffusers<0.36, huggingface-hub<0.36,
# datasets<5 and robot/teleop/logging packages that ACT and Diffusion inference never imports; this project runs torch
# 2.13.0 (CPU wheel), diffusers 0.43 and huggingface-hub 2.x. So, without replacing any installed package:
#   1. the extra's own dependencies (pyproject.toml [project.optional-dependencies] lerobot), which resolve cleanly
#      with torch 2.13; a pip dry run first, refusing anything that would replace an installed version;
#   2. torchvision (the release built for the installed torch) into a folder of its own, TORCHVISION_DIR of
#      policies/lerobot_policy.py (default: <venv>/lerobot-torchvision), which only the adapter puts on sys.path:
#      PyPI's Linux torchvision is a CUDA build whose C++ ops cannot load next to the CPU torch, and in site-packages
#      it would break `import torchvision` for everything that tries it (diffusers.training_utils does);
#   3. lerobot itself with --no-deps;
#   4. an import check of ACTPolicy and DiffusionPolicy through the adapter.
# Idempotent: a second run installs nothing. Usage: scripts/install-lerobot.sh [PYTHON]   (default: .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-${PYTHON:-.venv/bin/python}}"
LEROBOT_VERSION=0.4.4
TORCHVISION_VERSION=0.28.0 # requires torch==2.13.0
PIP=("$PY" -m pip --disable-pip-version-check)
say() { echo "install-lerobot: $*"; }

say "python: $PY"
mapfile -t REQS < <("$PY" -c '
import tomllib
with open("pyproject.toml", "rb") as f:
    print("\n".join(tomllib.load(f)["project"]["optional-dependencies"]["lerobot"]))
')
say "step 1: the extra's dependencies: ${REQS[*]}"
REPORT="$(mktemp)"
trap 'rm -f "$REPORT"' EXIT
"${PIP[@]}" install --dry-run --quiet --report "$REPORT" "${REQS[@]}"
NEW="$("$PY" - "$REPORT" <<'EOF'
import importlib.metadata as md
import json
import sys

with open(sys.argv[1]) as f:
    plan = [(p["metadata"]["name"], p["metadata"]["version"]) for p in json.load(f).get("install", [])]
clash = []
for name, version in plan:
    try:
        clash.append(f"{name} {md.version(name)} -> {version}")
    except md.PackageNotFoundError:
        pass
if clash:
    sys.exit("install-lerobot: refusing: pip would replace installed packages: " + ", ".join(clash))
print(" ".join(f"{n}=={v}" for n, v in plan))
EOF
)"
if [ -z "$NEW" ]; then
    say "step 1: all present, nothing to install"
else
    say "step 1: installing $NEW"
    "${PIP[@]}" install --quiet --no-deps $NEW
fi

TV_DIR="$("$PY" -c 'from policies.lerobot_policy import TORCHVISION_DIR; print(TORCHVISION_DIR)')"
TORCH="$("$PY" -c 'import importlib.metadata as m; print(m.version("torch").split("+")[0])')"
if [ "$TORCH" != "2.13.0" ]; then
    say "step 2: refusing: torchvision $TORCHVISION_VERSION is built for torch 2.13.0, this is torch $TORCH"
    exit 1
fi
if "$PY" -c 'import importlib.util, sys; sys.exit(importlib.util.find_spec("torchvision") is None)'; then
    say "step 2: a torchvision is installed in the environment already; the adapter uses that one"
elif [ -d "$TV_DIR/torchvision-$TORCHVISION_VERSION.dist-info" ]; then
    say "step 2: torchvision $TORCHVISION_VERSION already in $TV_DIR"
else
    say "step 2: pip install --no-deps --target $TV_DIR torchvision==$TORCHVISION_VERSION"
    rm -rf "$TV_DIR"
    "${PIP[@]}" install --quiet --no-deps --target "$TV_DIR" "torchvision==$TORCHVISION_VERSION"
fi

HAVE="$("$PY" -c 'import importlib.metadata as m; print(m.version("lerobot"))' 2>/dev/null || true)"
if [ "$HAVE" = "$LEROBOT_VERSION" ]; then
    say "step 3: lerobot $HAVE already installed"
else
    say "step 3: pip install --no-deps lerobot==$LEROBOT_VERSION${HAVE:+ (replacing $HAVE)}"
    "${PIP[@]}" install --quiet --no-deps "lerobot==$LEROBOT_VERSION"
fi

say "step 4: import check"
OMP_NUM_THREADS=1 "$PY" -c '
from policies.lerobot_policy import import_lerobot

lerobot = import_lerobot()
import torchvision
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

print(f"install-lerobot: ok: lerobot {lerobot.__version__} (torchvision {torchvision.__version__} from",
      f"{torchvision.__path__[0]}): {ACTPolicy.__name__} and {DiffusionPolicy.__name__} import")
'
