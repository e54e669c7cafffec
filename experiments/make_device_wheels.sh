#!/usr/bin/env bash
# Build .whl/, what experiments/gpu_session.sh needs carried to the device (Python 3.12, x86-64,
# no network there): the MuJoCo wheels, optax and tqdm (the tuning and sweep parts import them), evosax
# and dotmap (the many-leaf part's evolution strategy; the device's image has flax and matplotlib, its
# other needs), the Solo12 and Go2 data, and the CPU peers Pinocchio and OSQP.
# Run from the repository root after `make setup` (the robot data is copied from .venv):
#     bash experiments/make_device_wheels.sh
# The result is about 52 MB; .whl/ is git-ignored.
set -eu
PLAT="--only-binary=:all: --python-version 3.12 --implementation cp --platform manylinux_2_28_x86_64
      --platform manylinux_2_27_x86_64 --platform manylinux_2_24_x86_64 --platform manylinux_2_17_x86_64
      --platform manylinux2014_x86_64 --platform manylinux1_x86_64 --platform any"
rm -rf .whl && mkdir -p .whl
python3 -m pip download -q --no-deps $PLAT -d .whl mujoco==4.0.1 mujoco-core==4.0.1 mujoco-studio==4.0.1 \
    mujoco-studio-wasm==4.0.1 mujoco-mjx==3.17.0 trimesh==5.2.5 glfw==2.11.1 PyOpenGL==3.1.10 websockets==17.4 \
    optax==0.2.9 absl-py==2.5.1 tqdm==4.70.1 evosax==0.3.2 dotmap==1.3.30
data=$(.venv/bin/python -c "import jaxmpc.assets as a; print(a.example_robot_data_dir())")
mkdir -p .whl/erd/robots/go2_description && cp -r "$data/robots/solo_description" .whl/erd/robots/
# Go2's COLLADA visuals (5 MB) are left behind: MuJoCo reads only its STL collision meshes.
cp -r "$data"/robots/go2_description/{urdf,srdf,collisions} .whl/erd/robots/go2_description/
# Pinocchio's wheels with all of Boost are over the 64 MiB a call may carry: keep the shared
# libraries its Python modules load (by ldd) and pack them as the cmeel.prefix tree they expect.
tmp=$(mktemp -d)
python3 -m pip download -q $PLAT -d "$tmp/wheels" pin==4.1.0 osqp==1.1.3
for w in "$tmp"/wheels/*.whl; do
    case $(basename "$w") in numpy-*|scipy-*|setuptools-*|cloudpickle-*) ;; *) unzip -q -o "$w" -d "$tmp/site" ;; esac
done
pre="$tmp/site/cmeel.prefix"
out="$tmp/tree/cmeel.prefix"
mkdir -p "$out/lib/python3.12/site-packages"
cp -r "$pre"/lib/python3.12/site-packages/* "$out/lib/python3.12/site-packages/"
cp -r "$tmp"/site/{osqp,jinja2,markupsafe,joblib} "$out/lib/python3.12/site-packages/"
for f in $(find "$pre/lib/python3.12/site-packages" -name "*.so"); do
    LD_LIBRARY_PATH="$pre/lib" ldd "$f" | awk -v p="$pre" 'index($3, p) == 1 {print $3}'
done | sort -u | xargs -I{} cp {} "$out/lib/"
find "$tmp/tree" -name "*.so*" -exec strip --strip-unneeded {} + 2>/dev/null || true
tar cJf .whl/pin.tar.xz -C "$tmp/tree" .
rm -rf "$tmp"
du -sh .whl
