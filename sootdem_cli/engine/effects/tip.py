"""The three-facet pyramidal AFM tip: frictional contact, van der Waals attraction, its prescribed motion
and the cantilever's transfer function (model.md §8.3). Kernels: those of the substrate on the tip's
facets (engine/forces.py body_range), the tip motion and filter in engine/loop.py. Where the apex starts
is the scene's argument (``place``)."""

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.values import fill_friction, friction_params, value
from sootdem_cli.spec import GE0, GT0, Range, int_key, make_table, real_key

TABLE = "tip"
SCHEMA = make_table(TABLE, "three-facet pyramidal AFM tip and its motion", [
    *friction_params(TABLE, "particle-tip"),
    real_key(TABLE, "A", "J", 1e-18, "particle-tip Hamaker constant", GE0),
    real_key(TABLE, "h0", "m", 1e-9, "particle-tip saturation distance", GT0),
    real_key(TABLE, "v_afm", "m/s", 1.5, "largest tip speed", GE0),
    real_key(TABLE, "t_reversal", "s", 1.08e-8, "time at which the tip reverses", GE0),
    real_key(TABLE, "omega_trans", "rad/s", 4.39822972e8, "angular frequency of the AFM transfer function", GT0),
    int_key(TABLE, "n_force_pts", 10000, "number of force-displacement samples", Range(1)),
    real_key(TABLE, "reversal_sharpness", "1/s", 1e8, "rate of the tanh velocity reversal (hard-coded upstream)",
             GT0),
], effect=True, modes=("afm",))
BIT_NAMES = {p.EFF_TIP: "AFM tip", p.TIP_VDW: "tip van der Waals"}
BITS = tuple(BIT_NAMES)  # the first is the effect's own; the others refine it
COUNTERS = ("tip",)
ENERGIES = ("tip_elastic", "tip_vdw_potential", "work_tip")
SPRINGS = (p.TIP, "wall")  # the time-step check's springs: every primary against an immovable wall


def pack(tables, P, IP, r_part, cutoff) -> int:
    fill_friction(P, p.TIP, tables, SCHEMA)
    P[p.TIP_A] = float(value(tables, SCHEMA, "A"))
    P[p.TIP_H0] = float(value(tables, SCHEMA, "h0"))
    P[p.V_AFM] = float(value(tables, SCHEMA, "v_afm"))
    P[p.T_REV] = float(value(tables, SCHEMA, "t_reversal"))
    P[p.OMEGA_TRANS] = float(value(tables, SCHEMA, "omega_trans"))
    P[p.SHARPNESS] = float(value(tables, SCHEMA, "reversal_sharpness"))
    return p.EFF_TIP | (p.TIP_VDW if P[p.TIP_A] > 0.0 else 0)


def place(P, IP, apex_z: float | None, record_period: int) -> None:
    """Where the apex starts (m) and the steps between force-curve samples."""
    if apex_z is not None:
        P[p.TIP_Z0] = apex_z
    if record_period:
        IP[p.RECORD_PERIOD] = record_period
