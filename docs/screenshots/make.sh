#!/usr/bin/env bash
# Re-make the README's screenshots with `palpate screenshot` (headless: Qt offscreen + VTK offscreen).
# Usage: bash docs/screenshots/make.sh   (from the repository root; uses .venv/bin/python if present)
set -euo pipefail
cd "$(dirname "$0")/../.."
py=${PYTHON:-.venv/bin/python}
[ -x "$py" ] || py=python3
out=docs/screenshots
tmp=$(mktemp -d)
export QT_QPA_PLATFORM=offscreen PALPATE_SETTINGS="$tmp/settings.ini" PALPATE_LIBRARY="$tmp/library.sqlite" PYTHONPATH="$PWD"
unset DISPLAY
cleanup() { [ -n "${emu:-}" ] && kill "$emu" 2>/dev/null || true; rm -rf "$tmp"; }
trap cleanup EXIT

# Training: the default scenario (hidden tumour in liver), a taxel over the tumour selected
"$py" -m app screenshot --out "$out/training.png" --after 5 --select 3,2 --colour class

# Monitor: the device emulator streaming the breast phantom over a pty, coloured by modulus
"$py" -m app emulate --link "$tmp/sensor" --tissue breast-carcinoma --duration 60 >"$tmp/emu.log" 2>&1 &
emu=$!
# wait until it streams (building the simulated tissue takes a few seconds after the link is made)
for _ in $(seq 300); do grep -q "streaming" "$tmp/emu.log" 2>/dev/null && break; sleep 0.1; done
"$py" -m app screenshot --source "serial:$tmp/sensor" --out "$out/monitor.png" --after 6 --colour modulus --select 8,3

# Review: a short log with markers and alert edges, played from the start
"$py" docs/screenshots/make_review_log.py "$tmp/review.mcap"
"$py" -m app library add "$tmp/review.mcap" >/dev/null  # the Review list shows it (a library of its own)
"$py" -m app screenshot --source "log:$tmp/review.mcap" --out "$out/review.png" --after 4.6 --select 2,3 --colour class
