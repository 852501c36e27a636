#!/usr/bin/env bash
# Regenerates the shipped synthetic datasets (seeded, so byte-for-byte the same data).
set -euo pipefail
cd "$(dirname "$0")"
qcar-id simulate random rig_random.h5 --seed 11 --duration 60 --fd-rms 50 --noise 0.01 \
    --bias-a-s 0.05 --bias-a-u -0.05 --adc-bits 16 --ft-ac-hz 0.1 --force
qcar-id simulate random clean_random.h5 --seed 12 --duration 60 --force
qcar-id simulate sweep sweep.h5 --seed 13 --force
python3 rig_csv/make.py
python3 search_rig/make.py
