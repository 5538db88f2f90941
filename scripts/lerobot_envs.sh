#!/usr/bin/env bash
# Build the reference-reader environments: one virtual environment per LeRobot release,
# used only by the conformance tests (the real LeRobotDataset loads what tapvla exports).
# They live OUTSIDE the checkout, in
#     ${TAPVLA_LEROBOT_CACHE:-$HOME/.cache/tapvla-convert}/lerobot-<version>
# and are built once per machine: a rerun skips every env whose stamp file matches the
# recipe below, and rebuilds from scratch one that is missing, half-built or stale.
#
# usage: scripts/lerobot_envs.sh [--force] [VERSION ...]   build (default: all below)
#        scripts/lerobot_envs.sh --print-python VERSION     print that env's python, or
#                                                           exit 1 if it is not built
#        scripts/lerobot_envs.sh --list                     print each env and its state
# VERSION may be a prefix ("0.4", "0.3") of one listed below.
# Environment: TAPVLA_LEROBOT_CACHE (where), TAPVLA_LEROBOT_PYTHON (interpreter, >=3.10;
# default python3). tests/lerobot_env.py finds the same paths.
#
# Why these versions (checked on this machine, 2026-12):
# * lerobot 0.4.4 writes/reads dataset v3.0; 0.3.3 is the newest 0.3.x on the index
#   (0.3.2, 0.3.3 exist) and reads v2.1, as openpi's lerobot does.
# * torch: the CPU torch 2.13.0 on this disk is NOT usable. lerobot 0.4.4 pins
#   torch<2.11 and torchvision<0.26, 0.3.3 pins torch<2.8 and torchvision<0.23; both
#   import torchvision at module level (datasets/utils.py), PyPI's torchvision next to the
#   CPU torch fails to load its _C.so (it links libtorch_cuda.so: "operator
#   torchvision::nms does not exist"), and the video_backend="pyav" path of both lerobot
#   releases calls torchvision.io.VideoReader, which torchvision 0.28 and later (the only
#   ones that match torch 2.13/2.14 on this disk) no longer ship. So the pins are honoured
#   and a CUDA build comes from the index; it runs on the CPU here.
# * torch 2.7.1 + torchvision 0.22.1 satisfy BOTH releases' pins (one known-good pair for
#   both envs). It is a CUDA 12.6 build from the index, about 3.5 GB of wheels per env
#   (pip keeps no HTTP cache here, so each env downloads them): about 130 s and 6.5 GB per env.
# * torchcodec is a hard dependency of both on Linux x86_64; pip would pick 0.10, built
#   for torch 2.10. 0.5 is the release built for torch 2.7 (and allowed by both pins).
#   It still needs Debian's FFmpeg shared libraries to decode; the tests do not install
#   them and always pass video_backend="pyav".
set -euo pipefail

RECIPE=1 # bump when the install steps change, so old envs are rebuilt
CACHE=${TAPVLA_LEROBOT_CACHE:-${HOME:?HOME is unset}/.cache/tapvla-convert}
PY=${TAPVLA_LEROBOT_PYTHON:-python3}
VERSIONS=(0.4.4 0.3.3)
STAMP_NAME=tapvla-env.stamp

# The pip requirements of each env, one string each.
requirements() {
  case "$1" in
    0.4.4) echo "lerobot==0.4.4 torch==2.7.1 torchvision==0.22.1 torchcodec==0.5" ;;
    0.3.3) echo "lerobot==0.3.3 torch==2.7.1 torchvision==0.22.1 torchcodec==0.5" ;;
    *) return 1 ;;
  esac
}

# The statement that must import in each env for it to count as complete.
import_check() {
  case "$1" in
    0.4.*) echo "from lerobot.datasets.lerobot_dataset import LeRobotDataset, CODEBASE_VERSION; assert CODEBASE_VERSION == 'v3.0', CODEBASE_VERSION" ;;
    0.3.*) echo "from lerobot.datasets.lerobot_dataset import LeRobotDataset, CODEBASE_VERSION; assert CODEBASE_VERSION == 'v2.1', CODEBASE_VERSION" ;;
  esac
}

die() { echo "lerobot_envs: $*" >&2; exit 1; }

# Resolve a version or prefix to exactly one entry of VERSIONS.
resolve() {
  local want=$1 v hit=""
  for v in "${VERSIONS[@]}"; do
    if [ "$v" = "$want" ] || [[ "$v" == "$want".* ]]; then
      [ -z "$hit" ] || die "'$want' matches more than one version (${VERSIONS[*]})"
      hit=$v
    fi
  done
  [ -n "$hit" ] || die "unknown lerobot version '$want' (known: ${VERSIONS[*]})"
  echo "$hit"
}

env_dir() { echo "$CACHE/lerobot-$1"; }

# The interpreter, asked once (a pyenv shim costs half a second a call): its real path and
# version. The envs are made from the real path, so they do not depend on the shim.
PY_INFO=$("$PY" -c 'import sys; print(sys.executable); print("%d.%d.%d" % sys.version_info[:3]); print(int(sys.version_info >= (3, 10)))') ||
  die "cannot run $PY"
PY_EXE=$(sed -n 1p <<<"$PY_INFO")
PY_VERSION=$(sed -n 2p <<<"$PY_INFO")
[ "$(sed -n 3p <<<"$PY_INFO")" = 1 ] || die "$PY is Python $PY_VERSION; lerobot needs 3.10 or newer"

# What the stamp of a complete env says: the recipe, the requirements and the interpreter.
expected_stamp() {
  printf 'recipe=%s\nrequirements=%s\npython=%s\n' "$RECIPE" "$(requirements "$1")" "$PY_VERSION"
}

is_complete() {
  local dir
  dir=$(env_dir "$1")
  [ -x "$dir/bin/python" ] && [ -f "$dir/$STAMP_NAME" ] &&
    [ "$(sed -n '1,3p' "$dir/$STAMP_NAME")" = "$(expected_stamp "$1")" ]
}

build() {
  local v=$1 force=$2 dir t0 t1 reqs
  dir=$(env_dir "$v")
  reqs=$(requirements "$v")
  mkdir -p "$CACHE"
  # One builder per env at a time (two test runs starting together must not both build).
  exec 9>"$CACHE/.lerobot-$v.lock"
  if command -v flock >/dev/null; then flock 9; fi
  if [ "$force" = 0 ] && is_complete "$v"; then
    echo "lerobot $v: up to date ($dir)"
    exec 9>&-
    return 0
  fi
  local free_gb
  free_gb=$(df -Pk "$CACHE" | awk 'NR==2 {print int($4 / 1048576)}')
  [ "$free_gb" -ge 12 ] || echo "lerobot_envs: warning: only ${free_gb} GB free under $CACHE (an env takes about 7 GB)" >&2
  echo "lerobot $v: building $dir ($reqs)"
  t0=$(date +%s)
  rm -rf "$dir" # half-built or stale: start clean
  "$PY_EXE" -m venv "$dir"
  # One resolve for all pins together, so pip never swaps the torch it was given. The
  # filter drops this machine's harmless notes about absent local index folders.
  # shellcheck disable=SC2086 # the requirements are deliberately word-split
  "$dir/bin/python" -m pip install --no-input --progress-bar off -q $reqs \
    2> >(grep -v "^WARNING: Location '.*' is ignored" >&2)
  "$dir/bin/python" -c "$(import_check "$v")" ||
    die "lerobot $v: installed, but the import check failed; $dir is left unstamped"
  t1=$(date +%s)
  {
    expected_stamp "$v"
    printf 'built=%s\nseconds=%s\nsize=%s\n' "$(date -u +%Y-%m-%dT%H:%M:%SZ)" "$((t1 - t0))" \
      "$(du -sh "$dir" | cut -f1)"
  } >"$dir/$STAMP_NAME.tmp"
  mv "$dir/$STAMP_NAME.tmp" "$dir/$STAMP_NAME"
  echo "lerobot $v: built in $((t1 - t0)) s, $(du -sh "$dir" | cut -f1)"
  exec 9>&-
}

force=0
targets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --print-python)
      [ $# -ge 2 ] || die "--print-python needs a version"
      v=$(resolve "$2")
      is_complete "$v" || die "lerobot $v is not built under $CACHE; run scripts/lerobot_envs.sh $v"
      echo "$(env_dir "$v")/bin/python"
      exit 0
      ;;
    --list)
      for v in "${VERSIONS[@]}"; do
        if is_complete "$v"; then s=ready; else s=missing; fi
        echo "$v $s $(env_dir "$v")"
      done
      exit 0
      ;;
    --force) force=1 ;;
    -h | --help) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) die "unknown option $1 (see --help)" ;;
    *) targets+=("$(resolve "$1")") ;;
  esac
  shift
done
[ ${#targets[@]} -gt 0 ] || targets=("${VERSIONS[@]}")

for v in "${targets[@]}"; do
  build "$v" "$force"
done
for v in "${targets[@]}"; do
  echo "lerobot $v: $(env_dir "$v")  python: $(env_dir "$v")/bin/python"
done
