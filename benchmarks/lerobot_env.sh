#!/usr/bin/env bash
# A CPU-only environment with the lerobot package, for benchmarks/lerobot_roundtrip.py.
#
#   benchmarks/lerobot_env.sh ENV_DIR [LEROBOT_VERSION]    (0.4.4 writes v3.0, 0.3.3 writes v2.1)
#
# lerobot and keypose cannot share an environment here: lerobot pins torch<2.11 (pip would
# fetch a CUDA torch 2.10 and its nvidia wheels) and takes numpy 2, which robosuite 1.5 refuses.
# So lerobot is installed without its dependencies on top of the CPU torch, with only what its
# dataset code imports. PyPI's torchvision 0.28 is built against CUDA torch: its compiled ops do
# not load beside the CPU torch and `import torchvision` fails while registering them; the
# datasets code needs only torchvision.transforms, so the registration is skipped when the ops
# are missing (a one-line guard in torchvision/__init__.py of this environment only).
set -euo pipefail
ENV_DIR=${1:?usage: lerobot_env.sh ENV_DIR [LEROBOT_VERSION]}
VERSION=${2:-0.4.4}
PYTHON=${PYTHON:-python3}

case "$VERSION" in
  0.3.*) DATASETS='datasets>=2.19,<=3.6.0' ;;
  *)     DATASETS='datasets>=4.0,<5' ;;
esac

"$PYTHON" -m venv "$ENV_DIR"
PIP="$ENV_DIR/bin/pip"
"$PIP" install -q torch==2.13.0
"$PIP" install -q --no-deps "lerobot==$VERSION" torchvision==0.28.0
"$PIP" install -q "$DATASETS" 'huggingface-hub>=0.34.2,<0.36' 'av>=15,<16' 'jsonlines>=4,<5' \
  'packaging>=24.2,<26' 'einops>=0.8,<0.9' 'accelerate>=1.10,<2' pillow pandas pyarrow numpy h5py

"$ENV_DIR/bin/python" - <<'EOF'
import importlib.util, pathlib
init = pathlib.Path(importlib.util.find_spec("torchvision").origin)
text = init.read_text()
marker = "# keypose: ops missing beside the CPU torch"
old = "from torchvision import (\n    _autograd_registrations,\n    _meta_registrations,\n"
new = (f"if extension._has_ops():  {marker}\n"
       "    from torchvision import _autograd_registrations, _meta_registrations  # noqa: F401\n"
       "from torchvision import (\n")
if marker not in text:
    if old not in text:
        raise SystemExit(f"{init}: unexpected layout; cannot guard the op registration")
    init.write_text(text.replace(old, new))
EOF
"$ENV_DIR/bin/python" -c "from lerobot.datasets.lerobot_dataset import CODEBASE_VERSION as v; print('lerobot', '$VERSION', 'writes', v)" 2>/dev/null
