"""Named positions in the packed parameter vectors that the jitted engine reads.

The engine's kernels take plain arrays, never objects: every physical constant of a scene lives in one
float64 vector ``P`` and every integer setting in one int64 vector ``IP``, at the indices named here. The
scene (``scene/build.py``) is the only writer of these vectors.
"""

from __future__ import annotations

# A block of the 14 frictional spring-dashpot constants, in the order of the published decks.
K_N, G_N, K_T, G_T, MU_T, PHI_T, K_R, G_R, MU_R, PHI_R, K_O, G_O, MU_O, PHI_O = range(14)
FRICTION_KEYS = ("k_n", "gamma_n", "k_t", "gamma_t", "mu_t", "phi_t", "k_r", "gamma_r", "mu_r", "phi_r",
                 "k_o", "gamma_o", "mu_o", "phi_o")
BLOCK = 14

# Offsets of the blocks: particle-particle contact, necks (mu/phi unused), substrate, tip.
CONTACT = 0
BOND = 14
SUBSTRATE = 28
TIP = 42

# Scalars.
VDW_A = 56
VDW_H0 = 57
VDW_RC = 58          # centre-distance cutoff of the pair van der Waals force
COAT_FMAX = 59
COAT_CUT = 60        # f_coat_cutoff: centre distance of the sigmoid's midpoint
COAT_RATE = 61
COAT_RC = 62         # centre-distance cutoff of the pair coating force
SUB_A = 63
SUB_H0 = 64
TIP_A = 65
TIP_H0 = 66
SCOAT_FMAX = 67      # coating force towards a wetted substrate
SCOAT_CUT = 68       # midpoint distance from the centre to the substrate (f_coat_cutoff - r_part)
SCOAT_RATE = 69
APPLIED_F = 70
DRAG_C = 71
SPHERE_U = 72        # shrink speed of the coating sphere
SPHERE_R0 = 73
V_AFM = 74
T_REV = 75
SHARPNESS = 76
OMEGA_TRANS = 77
BOX_HALF = 78
DT = 79
PSI_N = 80
PSI_T = 81
PSI_R = 82
PSI_O = 83
BREAK_ENERGY_FACTOR = 84   # 0.5: true elastic energy; 1.0: the reference's k*xi^2 measure
SKIN = 85
LIST_RADIUS = 86     # centre distance below which a pair enters the neighbour list (cutoff + skin)
TIP_Z0 = 87          # initial apex height
MAX_SPEED = 88       # a primary faster than this stops the run (runaway, before it becomes NaN)
# Optional table of the soft pair forces (run.soft_table): F(d)/d at equal steps of d^2 in [S0, S1),
# stored in P itself after the named slots, from index N_P (so the table travels with the parameters).
TABLE_N = 89
TABLE_S0 = 90
TABLE_S1 = 91
TABLE_INV_DS = 92
NECK_REACH = 93      # run.r_verlet: how far the reference's necks act (REF_NECK_REACH)
# Multiple time stepping split by distance (run.soft_split): below this surface gap the soft forces act at
# every step, switched smoothly to the impulses beyond it (forces.soft_split_weight); 0: no split.
SOFT_SPLIT = 94
# Slots an effect that plugs in through the registry alone (engine/effects/, "field" effects) takes for its
# parameters: each picks the next free ones in its own module; tests/test_effects.py checks they never overlap.
EXTENSION_SLOTS = range(96, 128)
N_P = 128

# Integer settings.
FLAGS = 0
APPLIED_I = 1
APPLIED_J = 2
REBUILD_PERIOD = 3   # > 0 forces a fixed neighbour-list rebuild period
RECORD_PERIOD = 4    # steps between force-curve samples of the AFM tip
HEMISPHERE = 5
# Multiple time stepping: the soft pair forces (van der Waals, coating) are evaluated every SOFT_INTERVAL
# steps and applied as SOFT_INTERVAL-fold impulses (impulse r-RESPA); 1 evaluates them every step.
SOFT_INTERVAL = 6
N_IP = 8

# Effect bits of IP[FLAGS]: a scene switches on only the effects its deck names.
EFF_CONTACT = 1 << 0
EFF_NECK = 1 << 1
EFF_VDW = 1 << 2
EFF_COAT_PAIR = 1 << 3
EFF_SUBSTRATE = 1 << 4
EFF_TIP = 1 << 5
EFF_SURF_COAT = 1 << 6
EFF_SPHERE = 1 << 7
EFF_APPLIED = 1 << 8
EFF_WALLS = 1 << 9
BREAK_PSI = 1 << 10
BREAK_STRENGTH = 1 << 11
SUBSTRATE_VDW = 1 << 12
TIP_VDW = 1 << 13
# Dashpots on the half-step velocity (the reference's leapfrog) instead of the predicted end-of-step one.
LAGGED_DASHPOTS = 1 << 14
SOFT_TABLE = 1 << 15
# Behaviour bits of IP[FLAGS]: each brings back one behaviour of the published code ([model], docs/differences.md).
# Kernels test them at run time, so both behaviours share one compiled engine.
REF_TORSION = 1 << 16        # torsion spring projected onto the tangent plane and rescaled (model.md §3.4 Q1)
REF_COULOMB = 1 << 17        # Coulomb limit from the unclamped normal force (§3.4 Q2)
REF_ROLLING_ARM = 1 << 18    # rolling torque arm r instead of the contact arm r' (§3.2 step 8, §17 item 3)
REF_SPRING_ORDER = 1 << 19   # shear force from the spring before this step's increment (§3.2 step 7.7)
REF_TRIANGLE = 1 << 20       # closest point on a facet by the area-sum inside test, no tolerance (§8.1)
REF_FACET_VDW = 1 << 21      # one van der Waals (and coating) force per facet of a body (§8.2)
REF_FIRST_STEP = 1 << 22     # the leapfrog's start: springs advanced by two extra evaluations (§10)
REF_NECK_REACH = 1 << 23     # a neck acts only while its centre distance is below run.r_verlet (§11)

# Bits a registry-only effect takes (see EXTENSION_SLOTS). Each effect names its bits (BIT_NAMES).
EXTENSION_BITS = tuple(1 << k for k in range(32, 48))

# Counters of kernel evaluations, one per effect, so a test can prove an absent effect never ran. Those of
# the registry-only effects follow these (engine/effects COUNTER_NAMES, N_COUNTERS).
C_CONTACT, C_NECK, C_VDW, C_COAT, C_SUBSTRATE, C_TIP, C_SURF_COAT, C_SPHERE, C_APPLIED, C_WALLS, \
    C_REBUILDS, C_STEPS, C_BREAKS = range(13)
COUNTER_NAMES = ("contact", "necks", "vdw", "coating_pair", "substrate", "tip", "coating_substrate",
                 "coating_sphere", "applied_force", "walls", "neighbor_rebuilds", "steps", "necks_broken")

# Energy accumulated along the run (per thread, summed): dissipation and the work of external forces.
L_DAMPING, L_FRICTION, L_FRACTURE, L_WORK, L_TIP_WORK = range(5)
# The powers of the last evaluation: its force has had only the first of its two half-kicks at output time.
L_DAMPING_POWER, L_WORK_POWER, L_TIP_POWER = range(5, 8)
N_LEDGER = 8
LEDGER_NAMES = ("dissipated_damping", "dissipated_friction", "dissipated_fracture", "work_external",
                "work_tip")

# Per-chunk accumulator slots of a force evaluation (Scratch.acc), summed over the chunks by the loop.
A_DAMP = 0
A_FRIC = 1
A_WORK = 2
A_TIP_WORK = 3
A_TIP_FZ = 4           # z force of the tip's contacts on the primaries
A_BODY_OVERLAP = 5     # largest overlap of a primary with a rigid body, relative to its radius
A_BODY_OVERLAP_I = 6   # ... and that primary
A_TIP_FZ_SOFT = 7      # z force of the tip's soft forces on the primaries, without the impulse weight
A_FRACTURE = 8         # elastic energy of the necks a thread broke (loop.team_steps; the serial loop books it)
N_ACC = 16             # a row of 128 bytes: two threads never write one cache line

# What each thread of a persistent parallel region (loop.team_steps) posts for the others, a row per thread:
# its largest squared displacement since the rebuild, its first bad primary (-1: none) with the status code,
# its wall bounces and the necks it broke.
TM_MOVED2, TM_BAD, TM_CODE, TM_WALLS, TM_BROKEN = range(5)
N_TEAM = 16

# Tip state vector.
# TS_SOFT_FZ: z force of the tip's soft forces on the primaries at their last evaluation (no impulse weight).
TS_OFFSET, TS_VZ, TS_F_RAW, TS_F_APP, TS_DF_APP, TS_CANTILEVER_WORK, TS_SOFT_FZ = range(7)
N_TS = 8

# Status word returned by a chunk.
ST_OK = 0
ST_NONFINITE = 1
ST_STOP_REQUESTED = 2
ST_RECORD_FULL = 3
ST_BREAK_LOG_FULL = 4
ST_RUNAWAY = 5
ST_CRUSHED = 6
ST_REBUILD = 7   # internal to loop.advance: the region stopped after a drift for the list to be rebuilt
