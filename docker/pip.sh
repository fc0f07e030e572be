#!/bin/sh
# pip (install | wheel) ARGS into the image's venv: from /wheels alone, no network,
# when the build context brought a wheelhouse (docker/wheelhouse.sh); from PyPI otherwise.
set -eu
cmd="$1"; shift
if ls /wheels/*.whl >/dev/null 2>&1; then
  echo "pip $cmd: offline, from the wheelhouse ($(ls /wheels/*.whl | wc -l) wheels)"
  exec /opt/shoal/bin/pip "$cmd" --no-index --find-links /wheels "$@"
fi
echo "pip $cmd: no wheelhouse in docker/wheels, from PyPI"
exec /opt/shoal/bin/pip "$cmd" "$@"
