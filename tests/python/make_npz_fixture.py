#!/usr/bin/env python3
"""Writes tests/fixtures/numpy_savez.npz with numpy.savez (entries with data
descriptors), for the npz reader's interop test.

usage: make_npz_fixture.py OUT
"""
import sys

import numpy as np

np.savez(
    sys.argv[1],
    frame_a=np.arange(3, dtype=np.int32),
    uv=np.arange(12, dtype=np.float32).reshape(2, 3, 2),
    valid=np.array([[True, False, True]]),
)
