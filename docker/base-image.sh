#!/usr/bin/env bash
# Build a local base image for machines without a container registry.
#
#   docker/base-image.sh [--force] [--tag TAG]
#
# A minimal Debian bookworm (python3 3.11, venv, CA certificates) is made with
# debootstrap from the Debian mirror this host's apt already uses, and imported
# with `docker import` (an imported image has no environment or command: both are
# set here). Then `SHOAL_BASE_IMAGE=shoal-base:bookworm docker compose build`
# needs no registry. Bookworm because its python3 is 3.11, the Python the wheelhouse
# (docker/wheelhouse.sh) is built for. Needs root (debootstrap) and Docker.
set -euo pipefail

TAG=shoal-base:bookworm
FORCE=0
while [ $# -gt 0 ]; do
  case "$1" in
    --force) FORCE=1 ;;
    --tag) TAG="${2:?--tag needs a value}"; shift ;;
    -h|--help) sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "base-image.sh: unknown argument $1 (try --help)" >&2; exit 2 ;;
  esac
  shift
done

if [ "$FORCE" = 0 ] && docker image inspect "$TAG" >/dev/null 2>&1; then
  echo "base image $TAG exists ($(docker image inspect -f '{{.Size}}' "$TAG" | awk '{printf "%.0f MB", $1/1e6}')); --force rebuilds it"
  exit 0
fi
command -v debootstrap >/dev/null || {
  echo "base-image.sh: debootstrap is missing; install it (apt-get install debootstrap)" >&2; exit 1; }
[ "$(id -u)" = 0 ] || { echo "base-image.sh: debootstrap needs root" >&2; exit 1; }

# The mirror: the first Debian archive URI the host's apt is configured with
# (deb822 .sources files, then one-line sources.list entries); DEBIAN_MIRROR overrides.
mirror="${DEBIAN_MIRROR:-}"
if [ -z "$mirror" ]; then
  mirror=$(
    { for f in /etc/apt/sources.list.d/*.sources; do [ -f "$f" ] && cat "$f" && echo; done; } |
      awk 'BEGIN{RS=""} /(^|\n)Types:[^\n]*deb([ \t]|\n|$)/ && !/Enabled: *no/ {
             n = split($0, L, "\n"); uri = ""; suites = ""
             for (i = 1; i <= n; i++) {
               if (L[i] ~ /^URIs:/) uri = L[i]; if (L[i] ~ /^Suites:/) suites = L[i] }
             sub(/^URIs: */, "", uri); split(uri, U, " ")
             if (U[1] !~ /security/ && suites !~ /security/ && U[1] ~ /debian/) { print U[1]; exit } }'
  )
fi
if [ -z "$mirror" ] && [ -f /etc/apt/sources.list ]; then
  mirror=$(awk '$1 == "deb" { u = ($2 ~ /^\[/) ? $3 : $2
                              if (u !~ /security/ && u ~ /debian/) { print u; exit } }' /etc/apt/sources.list)
fi
[ -n "$mirror" ] || {
  echo "base-image.sh: no Debian mirror found in /etc/apt; set DEBIAN_MIRROR=http://<mirror>/debian" >&2; exit 1; }

root=$(mktemp -d /tmp/shoal-base.XXXXXX)
trap 'rm -rf "$root"' EXIT
echo "debootstrap bookworm from $mirror into $root (about a minute)"
start=$(date +%s)
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
  bookworm "$root" "$mirror" > "$root.log" 2>&1 || {
  echo "base-image.sh: debootstrap failed; last lines of $root.log:" >&2; tail -n 20 "$root.log" >&2; exit 1; }
# What an image does not need: package caches, documentation, locales.
rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/* \
       "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/*
find "$root"/usr/share/locale -mindepth 1 -maxdepth 1 ! -name 'C.*' -exec rm -rf {} +
tar -C "$root" --numeric-owner -c . | docker import \
  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'ENV LANG=C.UTF-8' \
  --change 'CMD ["python3"]' \
  --message "shoal base: debootstrap bookworm minbase + python3, python3-venv, ca-certificates" \
  - "$TAG" >/dev/null
rm -f "$root.log"
size=$(docker image inspect -f '{{.Size}}' "$TAG" | awk '{printf "%.0f MB", $1/1e6}')
echo "built $TAG ($size) in $(( $(date +%s) - start )) s; $(docker run --rm "$TAG" python3 --version)"
