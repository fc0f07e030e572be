#!/bin/sh
# overlay.sh STAMP DIR: copy the files of /opt/shoal newer than STAMP into DIR (same
# paths), i.e. what the last pip install added: one image layer of just that.
set -eu
mkdir -p "$2"
cd /
find opt/shoal -newer "$1" \( -type f -o -type l \) > /tmp/overlay-files
tar -cf - -T /tmp/overlay-files | tar -xf - -C "$2"
echo "overlay: $(wc -l < /tmp/overlay-files) files, $(du -sm "$2" | cut -f1) MB"
