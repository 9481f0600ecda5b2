"""Scene: everything the engine needs to run one deck, as plain arrays plus the list of active effects."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects import EFFECT_NAMES


@dataclass
class Scene:
    """Particles, necks, rigid bodies and packed parameters of one simulation.

    All SI. ``P`` and ``IP`` are the packed parameter vectors (engine/params.py); ``IP[FLAGS]`` holds the
    bits of the effects the deck switched on, and nothing else is evaluated.
    """

    x: np.ndarray
    radius: np.ndarray
    rho: float
    P: np.ndarray
    IP: np.ndarray
    v: np.ndarray | None = None
    w: np.ndarray | None = None
    fixed: np.ndarray | None = None
    necks: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    neck_strength: np.ndarray | None = None
    substrate_tris: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    tip_tris: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    record_capacity: int = 0
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        n = len(self.x)
        self.x = np.ascontiguousarray(self.x, dtype=np.float64).reshape(n, 3)
        self.radius = np.ascontiguousarray(np.broadcast_to(self.radius, (n,)), dtype=np.float64)
        self.v = np.zeros((n, 3)) if self.v is None else np.ascontiguousarray(self.v, dtype=np.float64)
        self.w = np.zeros((n, 3)) if self.w is None else np.ascontiguousarray(self.w, dtype=np.float64)
        self.fixed = (np.zeros(n, np.uint8) if self.fixed is None
                      else np.ascontiguousarray(self.fixed, dtype=np.uint8))
        self.necks = np.ascontiguousarray(self.necks, dtype=np.int64).reshape(-1, 2)
        if self.neck_strength is None:
            self.neck_strength = np.full(len(self.necks), np.inf)
        self.substrate_tris = np.ascontiguousarray(self.substrate_tris, dtype=np.float64).reshape(-1, 3, 3)
        self.tip_tris = np.ascontiguousarray(self.tip_tris, dtype=np.float64).reshape(-1, 3, 3)

    @property
    def n(self) -> int:
        return len(self.x)

    @property
    def mass(self) -> np.ndarray:
        return 4.0 / 3.0 * np.pi * self.radius ** 3 * self.rho

    @property
    def inertia(self) -> np.ndarray:
        return 0.4 * self.mass * self.radius ** 2

    @property
    def dt(self) -> float:
        return float(self.P[p.DT])

    def has(self, bit: int) -> bool:
        return bool(self.IP[p.FLAGS] & bit)

    def active_effects(self) -> list[str]:
        return [name for bit, name in EFFECT_NAMES.items() if self.IP[p.FLAGS] & bit]


def new_parameter_vectors():
    P = np.zeros(p.N_P)
    IP = np.zeros(p.N_IP, np.int64)
    P[p.SHARPNESS] = 1e8
    P[p.BREAK_ENERGY_FACTOR] = 0.5
    return P, IP
