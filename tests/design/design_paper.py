"""The paper's plants and paths, shared by the design tests."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "deploy" / "scenarios"
DESIGN_BIN = Path(sys.executable).parent / "design"


def plant_1():
    A = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -2.0]])
    B = np.array([[0], [0], [2.0]])
    return A, B


def plant_2():
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]])
    B = np.vstack([np.zeros((2, 2)), np.eye(2)])
    return A, B


def plant_3():
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3, 2], A[4, 2] = -0.2003, 0.2003
    A[3, 3] = A[4, 4] = -0.2003   # the sign correction of NOTES.md
    A[5, 5] = -1.6129
    B = np.array([[0, 0, 0, 0.9441, 0.9441, -28.7097],
                  [0, 0, 0, 0.9441, 0.9441, 28.7097]]).T
    return A, B


