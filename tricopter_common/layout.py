"""The two vector layouts every process shares: the plant state y and the pose reference r.

The one definition of which float is what; code indexes y and r through these names, never with
raw numbers (``y[STATE.Q]``, ``r[REF.X]``, ``y[va_q(i)]``).

Plant state y (34 floats, z-up world I_R, paper Section II):

    X      y[0:3]    base CM position, world [m]
    Q      y[3:7]    base attitude Q (base -> world), quaternion (w, x, y, z)
    V      y[7:10]   base CM velocity, world [m/s]
    W      y[10:13]  omega_b: base angular velocity wrt I_R, in I_b [rad/s]
    VA i (i = 0, 1, 2), at o = 13 + 7 i:
    va_q(i)  y[o:o+4]    Q_i (VA i -> base), quaternion
    va_w(i)  y[o+4:o+7]  omega_m: absolute angular velocity of VA i wrt I_R, in I_i (spin included) [rad/s]

Reference r (19 floats; what (9) and the pose controller track):

    X      r[0:3]    x_d, world [m]
    V      r[3:6]    v_d, world [m/s]
    A      r[6:9]    a_d, world [m/s^2]
    Q      r[9:13]   q_d (w, x, y, z), Q_d base -> world
    W      r[13:16]  b_omega_d, desired body frame [rad/s] (dQ_d/dt = Q_d S(b_omega_d))
    W_DOT  r[16:19]  b_omega_d', desired body frame [rad/s^2]
"""

from __future__ import annotations

N_VA = 3


class StateLayout:
    """Names of y's parts (class attributes; one instance, STATE)."""

    X = slice(0, 3)
    Q = slice(3, 7)
    V = slice(7, 10)
    W = slice(10, 13)
    VA0 = 13  # the first VA's block
    VA_STRIDE = 7  # q (4) then omega (3) per VA
    VA_W = 4  # omega's offset in a VA block (after its quaternion)
    SIZE = 34

    def va(self, i: int) -> int:
        """Offset of VA i's block (its quaternion, then its angular velocity)."""
        return self.VA0 + self.VA_STRIDE * i


class RefLayout:
    """Names of r's parts (class attributes; one instance, REF)."""

    X = slice(0, 3)
    V = slice(3, 6)
    A = slice(6, 9)
    Q = slice(9, 13)
    W = slice(13, 16)
    W_DOT = slice(16, 19)
    SIZE = 19


STATE = StateLayout()
REF = RefLayout()
N_STATE = STATE.SIZE
REF_SIZE = REF.SIZE


def va_q(i: int) -> slice:
    """VA i's quaternion Q_i (VA -> base) in y."""
    o = STATE.va(i)
    return slice(o, o + 4)


def va_w(i: int) -> slice:
    """VA i's absolute angular velocity omega_m (in I_i) in y."""
    o = STATE.va(i) + STATE.VA_W
    return slice(o, o + 3)


QUAT_SLICES = (STATE.Q, va_q(0), va_q(1), va_q(2))  # the four unit quaternions of y
assert STATE.va(N_VA) == STATE.SIZE

# The same offsets as plain ints, for numba kernels (which index with at3/at4(a, offset)):
Y_X, Y_Q, Y_V, Y_W = STATE.X.start, STATE.Q.start, STATE.V.start, STATE.W.start
R_X, R_V, R_A, R_Q, R_W, R_W_DOT = REF.X.start, REF.V.start, REF.A.start, REF.Q.start, REF.W.start, REF.W_DOT.start
# VA i's block starts at Y_VA0 + Y_VA_STRIDE * i, its omega Y_VA_W into it (a kernel cannot call STATE.va)
Y_VA0, Y_VA_STRIDE, Y_VA_W = STATE.VA0, STATE.VA_STRIDE, STATE.VA_W
Y_QUATS = tuple(sl.start for sl in QUAT_SLICES)  # where the four quaternions start (a constant tuple in numba)


class ReadingLayout:
    """Names of one period's sensor readings r_s (``READING``; plant/sensors.py writes them,
    autopilot/estimator.py reads them). Frames: I_b for the IMU, the joints of docs/model.md 2.8,
    the world for vision.

        GYRO      [0:3]    rad/s, the base's mean rate over the last period (delta angle / dt)
        ACCEL     [3:6]    m/s^2, specific force at the IMU (delta velocity / dt), I_b
        ENC       [6:12]   rad, (theta_1, theta_2) of VA 0, 1, 2
        ESC       [12:15]  rad/s, each rotor's spin rate relative to its gimbal (signed)
        VIS_NEW   [15]     1.0 if a vision sample arrived this period, else 0.0
        VIS_T     [16]     s, the time it was captured (simulated)
        VIS_X     [17:20]  m, base CM position, world
        VIS_Q     [20:24]  base attitude (w, x, y, z)
        GNSS_NEW  [24]     1.0 if a GNSS fix arrived this period (outdoor)
        GNSS_T    [25]     s, its epoch (simulated)
        GNSS_X    [26:29]  m, the CM's position, world (the receiver's, mapped to the local frame)
        GNSS_V    [29:32]  m/s, its velocity, world
        BARO_NEW  [32]     1.0 if a barometer sample was taken this period
        BARO_H    [33]     m, height above the world origin
        MAG_NEW   [34]     1.0 if a magnetometer sample was taken this period
        MAG       [35:38]  gauss, the field in I_b
    """

    GYRO = slice(0, 3)
    ACCEL = slice(3, 6)
    ENC = slice(6, 12)
    ESC = slice(12, 15)
    VIS_NEW = 15
    VIS_T = 16
    VIS_X = slice(17, 20)
    VIS_Q = slice(20, 24)
    GNSS_NEW = 24
    GNSS_T = 25
    GNSS_X = slice(26, 29)
    GNSS_V = slice(29, 32)
    BARO_NEW = 32
    BARO_H = 33
    MAG_NEW = 34
    MAG = slice(35, 38)
    SIZE = 38


READING = ReadingLayout()
N_READING = READING.SIZE
# plain ints for kernels
S_GYRO, S_ACCEL, S_ENC, S_ESC = READING.GYRO.start, READING.ACCEL.start, READING.ENC.start, READING.ESC.start
S_VIS_NEW, S_VIS_T, S_VIS_X, S_VIS_Q = READING.VIS_NEW, READING.VIS_T, READING.VIS_X.start, READING.VIS_Q.start
S_GNSS_NEW, S_GNSS_T, S_GNSS_X, S_GNSS_V = READING.GNSS_NEW, READING.GNSS_T, READING.GNSS_X.start, READING.GNSS_V.start
S_BARO_NEW, S_BARO_H, S_MAG_NEW, S_MAG = READING.BARO_NEW, READING.BARO_H, READING.MAG_NEW, READING.MAG.start
