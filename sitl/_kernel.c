/* The vehicle's 400 Hz loop, compiled: the inner loop (attitude -> rate -> mixer) and the
 * rigid-body step, run for the ticks between two outer-loop updates.
 *
 * This is a transcription, operation for operation, of two Python functions that remain the
 * reference: ``sitl.autopilot.control.make_inner_loop``'s ``inner`` and
 * ``sitl.physics.make_step``'s ``step``, with ``sitl.vehicle.Vehicle``'s ground test between
 * them. Every expression keeps the Python's order of evaluation, and the module is built
 * without fused multiply-adds and without the compiler's own sin/cos (setup.py), so
 * that it gives the same IEEE doubles, bit for bit, as the Python:
 * tests/sitl/test_kernel.py flies both and compares every state. What the kernel does not
 * do it hands back to the Python: a contact with the ground (ArduPilot's "SIM Hit ground"
 * and the crash test), a wreck, and air above the tropopause.
 *
 * The models, their sources and their parameters are documented once, in sitl.airframe,
 * sitl.physics and sitl.autopilot.control; the constants arrive as the packed doubles of
 * their ``StepConstants`` and ``InnerConstants``, in those NamedTuples' order.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

typedef struct {
    double alpha, tmax_rho, inv_vmax2, vfull, k, km, m, half_cda, k_mom, ixx, iyy, izz, weight,
        dt_m, g_dt, r_e, h_top, lapse, rho0, n_rho, home_alt_m, dt_s;
} StepConstants;

typedef struct {
    double kar, kap, kay, prr, prp, pry, irr, irp, iry, drr, drp, dry, imr, imp, imy, mr, mp,
        my, thrust_scale, rate_hz, spin_min, headroom, shape_k, amr, amp, lin_r, lin_p,
        step_r, step_p, dt_s;
} InnerConstants;

enum { STATE_N = 17, TARGET_N = 6, RATE_N = 12 };

/* control.sqrt_controller */
static double sqrt_controller(double error, double p, double accel_max)
{
    if (accel_max <= 0.0 || p <= 0.0)
        return error * p;
    double linear = accel_max / (p * p);
    if (fabs(error) <= linear)
        return error * p;
    return copysign(sqrt(2.0 * accel_max * (fabs(error) - 0.5 * linear)), error);
}

/* control._sqrt_step */
static double sqrt_step(double error, double p, double accel_max, double dt_s)
{
    double rate = sqrt_controller(error, p, accel_max);
    double limit = fabs(error) / dt_s;
    return (-limit < rate && rate < limit) ? rate : (rate > 0.0 ? limit : -limit);
}

static double clamp_sym(double v, double lim)
{
    return (-lim < v && v < lim) ? v : (v > 0.0 ? lim : -lim);
}

/* control.make_inner_loop's inner: s (17) and t (6) in; cmd (4) and rs (12, in and out). */
static void inner(const InnerConstants *c, const double *s, const double *t, double *rs,
                  int armed, double gain, double *cmd)
{
    if (!armed) {
        cmd[0] = cmd[1] = cmd[2] = cmd[3] = 0.0;
        for (int i = 0; i < RATE_N; i++)
            rs[i] = 0.0;
        return;
    }
    double qw = s[6], qx = s[7], qy = s[8], qz = s[9];
    double p = s[10], q = s[11], r = s[12];
    double tw = t[0], tx = t[1], ty = t[2], tz = t[3], thrust = t[4], yaw_ff = t[5];
    double ffx = 0.0, ffy = 0.0, ffz = yaw_ff;
    double sw, sx, sy, sz, wx, wy;
    if (c->shape_k > 0.0) {
        sw = rs[6], sx = rs[7], sy = rs[8], sz = rs[9], wx = rs[10], wy = rs[11];
        if (sw == 0.0 && sx == 0.0 && sy == 0.0 && sz == 0.0) {
            sw = qw, sx = qx, sy = qy, sz = qz;
        }
        double ew = sw * tw + sx * tx + sy * ty + sz * tz;
        double sgn = ew >= 0.0 ? 2.0 : -2.0;
        double ax = sgn * (sw * tx - sx * tw - sy * tz + sz * ty);
        double ay = sgn * (sw * ty + sx * tz - sy * tw - sz * tx);
        double az = sgn * (sw * tz - sx * ty + sy * tx - sz * tw);
        double dx = (-c->lin_r < ax && ax < c->lin_r)
                        ? ax * c->shape_k
                        : sqrt_step(ax, c->shape_k, c->amr, c->dt_s);
        double dy = (-c->lin_p < ay && ay < c->lin_p)
                        ? ay * c->shape_k
                        : sqrt_step(ay, c->shape_k, c->amp, c->dt_s);
        wx = (wx - c->step_r < dx && dx < wx + c->step_r)
                 ? dx
                 : (dx > wx ? wx + c->step_r : wx - c->step_r);
        wy = (wy - c->step_p < dy && dy < wy + c->step_p)
                 ? dy
                 : (dy > wy ? wy + c->step_p : wy - c->step_p);
        wx = clamp_sym(wx, c->mr);
        wy = clamp_sym(wy, c->mp);
        double hx = 0.5 * wx * c->dt_s, hy = 0.5 * wy * c->dt_s, hz = 0.5 * az;
        double nw = sw - sx * hx - sy * hy - sz * hz;
        double nx = sx + sw * hx + sy * hz - sz * hy;
        double ny = sy + sw * hy + sz * hx - sx * hz;
        double nz = sz + sw * hz + sx * hy - sy * hx;
        double n = 1.0 / sqrt(nw * nw + nx * nx + ny * ny + nz * nz);
        sw = nw * n, sx = nx * n, sy = ny * n, sz = nz * n;
        tw = sw, tx = sx, ty = sy, tz = sz;
        ffx = wx, ffy = wy;
    } else {
        sw = sx = sy = sz = wx = wy = 0.0;
    }
    double ew = qw * tw + qx * tx + qy * ty + qz * tz;
    double ex = qw * tx - qx * tw - qy * tz + qz * ty;
    double ey = qw * ty + qx * tz - qy * tw - qz * tx;
    double ez = qw * tz - qx * ty + qy * tx - qz * tw;
    if (ew < 0.0) {
        ex = -ex, ey = -ey, ez = -ez;
    }
    double rc_p = clamp_sym(2.0 * c->kar * ex + ffx, c->mr);
    double rc_q = clamp_sym(2.0 * c->kap * ey + ffy, c->mp);
    double rc_r = clamp_sym(2.0 * c->kay * ez + ffz, c->my);
    double e_p = rc_p - p, e_q = rc_q - q, e_r = rc_r - r;
    double i_p = clamp_sym(rs[0] + c->irr * e_p * c->dt_s, c->imr);
    double i_q = clamp_sym(rs[1] + c->irp * e_q * c->dt_s, c->imp);
    double i_r = clamp_sym(rs[2] + c->iry * e_r * c->dt_s, c->imy);
    double g = gain;
    double roll = (c->prr * e_p + i_p - c->drr * (p - rs[3]) * c->rate_hz) * g;
    double pitch = (c->prp * e_q + i_q - c->drp * (q - rs[4]) * c->rate_hz) * g;
    double yaw = (c->pry * e_r + i_r - c->dry * (r - rs[5]) * c->rate_hz) * g;

    /* Mixer (QUAD/X): motor 1 FR, 2 RL, 3 FL, 4 RR; 1 and 2 counter-clockwise. */
    double headroom = c->headroom;
    double thr = thrust * c->thrust_scale * g;
    double rp1 = 0.5 * (pitch - roll);
    double rp3 = 0.5 * (pitch + roll);
    double rp2 = -rp1, rp4 = -rp3;
    double rp_span = 2.0 * (fabs(rp1) > fabs(rp3) ? fabs(rp1) : fabs(rp3));
    if (rp_span > headroom) {
        double k = headroom / rp_span;
        rp1 = rp1 * k, rp2 = rp2 * k, rp3 = rp3 * k, rp4 = rp4 * k;
        rp_span = headroom;
    }
    double y = 0.5 * yaw;
    double y_room = 0.5 * (headroom - rp_span);
    y = clamp_sym(y, y_room);
    double m1 = thr + rp1 + y, m2 = thr + rp2 + y, m3 = thr + rp3 - y, m4 = thr + rp4 - y;
    double hi = m1 > m2 ? m1 : m2;
    hi = hi > m3 ? hi : m3;
    hi = hi > m4 ? hi : m4;
    double lo = m1 < m2 ? m1 : m2;
    lo = lo < m3 ? lo : m3;
    lo = lo < m4 ? lo : m4;
    double shift = hi > 1.0 ? 1.0 - hi : (lo < c->spin_min ? c->spin_min - lo : 0.0);
    cmd[0] = m1 + shift, cmd[1] = m2 + shift, cmd[2] = m3 + shift, cmd[3] = m4 + shift;
    rs[0] = i_p, rs[1] = i_q, rs[2] = i_r, rs[3] = p, rs[4] = q, rs[5] = r;
    rs[6] = sw, rs[7] = sx, rs[8] = sy, rs[9] = sz, rs[10] = wx, rs[11] = wy;
}

static double rotor(double w, double u, double alpha)
{
    return w + (((u > 0.0) ? ((u < 1.0) ? sqrt(u) : 1.0) : 0.0) * alpha - w * alpha);
}

/* physics.make_step's step, below the tropopause: s (17) in, out (17). */
static void step(const StepConstants *c, const double *s, const double *cmd,
                 const double *wind, double ground_down_m, double battery_v, double *out)
{
    double n = s[0], e = s[1], d = s[2], vn = s[3], ve = s[4], vd = s[5];
    double qw = s[6], qx = s[7], qy = s[8], qz = s[9], p = s[10], q = s[11], r = s[12];
    double w1 = rotor(s[13], cmd[0], c->alpha), w2 = rotor(s[14], cmd[1], c->alpha);
    double w3 = rotor(s[15], cmd[2], c->alpha), w4 = rotor(s[16], cmd[3], c->alpha);
    double dt_s = c->dt_s;
    double alt = c->home_alt_m - d;
    double h = c->r_e * alt / (c->r_e + alt);
    double rho = c->rho0 * pow(1.0 - c->lapse * h, c->n_rho);
    double tfull = c->tmax_rho * rho * battery_v * battery_v * c->inv_vmax2;
    double t1 = tfull * w1 * w1, t2 = tfull * w2 * w2, t3 = tfull * w3 * w3,
           t4 = tfull * w4 * w4;
    double thrust = t1 + t2 + t3 + t4;

    double tx = qx + qx, ty = qy + qy, tz = qz + qz;
    double xx = qx * tx, yy = qy * ty, zz2 = qz * tz;
    double xy = qx * ty, xz = qx * tz, yz = qy * tz;
    double wx = qw * tx, wy = qw * ty, wz = qw * tz;
    double r00 = 1.0 - yy - zz2, r10 = xy + wz, r20 = xz - wy;
    double r01 = xy - wz, r11 = 1.0 - xx - zz2, r21 = yz + wx;
    double zx = xz + wy, zy = yz - wx, zz = 1.0 - xx - yy;
    double an = vn - wind[0], ae = ve - wind[1], ad = vd - wind[2];
    double bx = r00 * an + r10 * ae + r20 * ad;
    double by = r01 * an + r11 * ae + r21 * ad;
    double bz = zx * an + zy * ae + zz * ad;
    double cd = c->half_cda * rho;
    double fx = -cd * bx * (bx > 0.0 ? bx : -bx);
    double fy = -cd * by * (by > 0.0 ? by : -by);
    double fz = -cd * bz * (bz > 0.0 ? bz : -bz) - thrust;
    double mom = c->k_mom * sqrt(rho * tfull) * (w1 + w2 + w3 + w4);
    vn = vn + (r00 * fx + r01 * fy + zx * fz - mom * an) * c->dt_m;
    ve = ve + (r10 * fx + r11 * fy + zy * fz - mom * ae) * c->dt_m;
    vd = vd + ((r20 * fx + r21 * fy + zz * fz - mom * ad) * c->dt_m + c->g_dt);
    n = n + vn * dt_s;
    e = e + ve * dt_s;
    d = d + vd * dt_s;

    double tau_x = c->k * (-t1 + t2 + t3 - t4);
    double tau_y = c->k * (t1 - t2 + t3 - t4);
    double tau_z = c->km * (t1 + t2 - t3 - t4);
    p = p + (tau_x - (c->izz - c->iyy) * q * r) / c->ixx * dt_s;
    q = q + (tau_y - (c->ixx - c->izz) * p * r) / c->iyy * dt_s;
    r = r + (tau_z - (c->iyy - c->ixx) * p * q) / c->izz * dt_s;
    double rate = sqrt(p * p + q * q + r * r);
    if (rate > 1e-12) {
        double half = 0.5 * rate * dt_s;
        double cs = cos(half);
        double sk = sin(half) / rate;
        double dx = p * sk, dy = q * sk, dz = r * sk;
        double nw = qw * cs - qx * dx - qy * dy - qz * dz;
        double nx = qw * dx + qx * cs + qy * dz - qz * dy;
        double ny = qw * dy - qx * dz + qy * cs + qz * dx;
        double nz = qw * dz + qx * dy - qy * dx + qz * cs;
        double inv = 1.0 / sqrt(nw * nw + nx * nx + ny * ny + nz * nz);
        qw = nw * inv, qx = nx * inv, qy = ny * inv, qz = nz * inv;
    }

    if (d >= ground_down_m) {
        d = ground_down_m;
        vd = (0.0 < vd) ? 0.0 : vd; /* Python's min(vd, 0.0) */
        if (thrust < c->weight * zz) {
            vn = ve = vd = 0.0;
            p = q = r = 0.0;
            double yaw = atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz));
            qw = cos(0.5 * yaw), qx = 0.0, qy = 0.0, qz = sin(0.5 * yaw);
        }
    }
    double v[STATE_N] = {n, e, d, vn, ve, vd, qw, qx, qy, qz, p, q, r, w1, w2, w3, w4};
    memcpy(out, v, sizeof v);
}

/* Below the tropopause, where the step's density is the troposphere's law. */
static int troposphere(const StepConstants *c, double d)
{
    double alt = c->home_alt_m - d;
    double h = c->r_e * alt / (c->r_e + alt);
    return h < c->h_top;
}

static int read_doubles(PyObject *tuple, double *out, Py_ssize_t n, const char *what)
{
    if (!PyTuple_Check(tuple) || PyTuple_GET_SIZE(tuple) != n) {
        PyErr_Format(PyExc_TypeError, "%s: a tuple of %zd floats", what, n);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(tuple, i));
        if (out[i] == -1.0 && PyErr_Occurred())
            return -1;
    }
    return 0;
}

static int read_constants(PyObject *bytes, void *out, size_t size, const char *what)
{
    if (!PyBytes_Check(bytes) || (size_t)PyBytes_GET_SIZE(bytes) != size) {
        PyErr_Format(PyExc_TypeError, "%s: %zu packed doubles", what, size / sizeof(double));
        return -1;
    }
    memcpy(out, PyBytes_AS_STRING(bytes), size);
    return 0;
}

static PyObject *new_tuple(PyObject *cls, const double *v, Py_ssize_t n)
{
    if (!PyType_Check(cls) || !PyType_IsSubtype((PyTypeObject *)cls, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "a tuple type");
        return NULL;
    }
    PyTypeObject *type = (PyTypeObject *)cls;
    PyObject *t = type->tp_alloc(type, n);
    if (t == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

PyDoc_STRVAR(run_doc,
"run(ticks, state, target, rate_state, armed, wind, ground, battery_v, gain, step_constants,\n"
"    inner_constants, state_type, rate_type) -> (done, state, rate_state, before)\n\n"
"Up to ``ticks`` physics ticks of inner loop and step. ``ground`` is the terrain plane\n"
"(c0, gn, ge): down = c0 - gn*n - ge*e. Stops early after a tick that meets the ground,\n"
"with ``before`` the state before it (the caller handles the contact), or before a tick\n"
"above the tropopause (``before`` None).");

static PyObject *run(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError, "run() takes 13 arguments");
        return NULL;
    }
    Py_ssize_t ticks = PyLong_AsSsize_t(args[0]);
    if (ticks == -1 && PyErr_Occurred())
        return NULL;
    double s[STATE_N], t[TARGET_N], rs[RATE_N], wind[3], ground[3], cmd[4], next[STATE_N];
    StepConstants sc;
    InnerConstants ic;
    if (read_doubles(args[1], s, STATE_N, "state") < 0 ||
        read_doubles(args[2], t, TARGET_N, "target") < 0 ||
        read_doubles(args[3], rs, RATE_N, "rate_state") < 0 ||
        read_doubles(args[5], wind, 3, "wind") < 0 ||
        read_doubles(args[6], ground, 3, "ground") < 0 ||
        read_constants(args[9], &sc, sizeof sc, "step_constants") < 0 ||
        read_constants(args[10], &ic, sizeof ic, "inner_constants") < 0)
        return NULL;
    int armed = PyObject_IsTrue(args[4]);
    if (armed < 0)
        return NULL;
    double battery_v = PyFloat_AsDouble(args[7]);
    if (battery_v == -1.0 && PyErr_Occurred())
        return NULL;
    double gain = PyFloat_AsDouble(args[8]);
    if (gain == -1.0 && PyErr_Occurred())
        return NULL;

    Py_ssize_t done = 0;
    int contact = 0;
    double before[STATE_N];
    while (done < ticks && troposphere(&sc, s[2])) {
        inner(&ic, s, t, rs, armed, gain, cmd);
        double g = ground[0] - ground[1] * s[0] - ground[2] * s[1];
        step(&sc, s, cmd, wind, g, battery_v, next);
        done++;
        contact = next[2] >= g && g > s[2];
        if (contact)
            memcpy(before, s, sizeof before);
        memcpy(s, next, sizeof s);
        if (contact)
            break;
    }
    /* The Python's math raises where a blown-up state (inf, a square root of a negative)
     * reaches it; the C would carry NaN on. Loud in both. */
    for (int i = 0; i < STATE_N; i++) {
        if (!isfinite(s[i])) {
            PyErr_Format(PyExc_ValueError,
                         "math domain error: the vehicle's state is not finite after %zd ticks",
                         done);
            return NULL;
        }
    }
    PyObject *state = new_tuple(args[11], s, STATE_N);
    PyObject *rate = new_tuple(args[12], rs, RATE_N);
    PyObject *prior = contact ? new_tuple(args[11], before, STATE_N) : Py_NewRef(Py_None);
    if (state == NULL || rate == NULL || prior == NULL) {
        Py_XDECREF(state);
        Py_XDECREF(rate);
        Py_XDECREF(prior);
        return NULL;
    }
    return Py_BuildValue("(nNNN)", done, state, rate, prior);
}

/* --- the outer loop's controllers (sitl.autopilot.control), at 50 Hz ------------------- */

/* Their Python raises where its float arithmetic would (a division by zero, a square root of
 * a negative, the tangent of an infinity): so do these, with the Python's messages. */
static int outer_error;

static double pdiv(double a, double b)
{
    if (b == 0.0) {
        if (!outer_error) {
            PyErr_SetString(PyExc_ZeroDivisionError, "float division by zero");
            outer_error = 1;
        }
        return 0.0;
    }
    return a / b;
}

static double domain(double (*f)(double), double x, int bad)
{
    if (bad) {
        if (!outer_error) {
            PyErr_SetString(PyExc_ValueError, "math domain error");
            outer_error = 1;
        }
        return 0.0;
    }
    return f(x);
}

#define PSQRT(x) domain(sqrt, (x), (x) < 0.0)
#define PTAN(x) domain(tan, (x), isinf(x))
#define PCOS(x) domain(cos, (x), isinf(x))
#define PSIN(x) domain(sin, (x), isinf(x))

/* Python's max(a, b) and min(a, b): the first argument unless the second is beyond it. */
static double pmax(double a, double b) { return b > a ? b : a; }
static double pmin(double a, double b) { return b < a ? b : a; }

/* math.hypot(a, b) as CPython 3.11 computes it, not as libm's hypot does: the coordinates
 * scaled by the power of two below the larger, each square split (Veltkamp) into two exact
 * parts and summed with compensation, the root corrected once by its own residual. The
 * outer loop's norms are the Python's to the bit only this way (test_kernel.py checks it
 * against math.hypot over magnitudes from subnormal to huge). */
static double phypot(double a, double b)
{
    const double split = 134217729.0; /* 2**27 + 1 */
    double v[2] = {fabs(a), fabs(b)};
    int nan = isnan(v[0]) || isnan(v[1]);
    double big = 0.0;
    for (int i = 0; i < 2; i++)
        if (v[i] > big)
            big = v[i];
    if (isinf(big))
        return big;
    if (nan)
        return NAN;
    if (big == 0.0)
        return big;
    int e;
    frexp(big, &e);
    double sum = 1.0, c1 = 0.0, c2 = 0.0, c3 = 0.0, old, x, t, hi, lo;
    if (e < -1023) { /* subnormal: scale by the larger itself */
        for (int i = 0; i < 2; i++) {
            x = v[i] / big;
            x = x * x;
            old = sum;
            sum += x;
            c1 += (old - sum) + x;
        }
        return big * sqrt(sum - 1.0 + c1);
    }
    double scale = ldexp(1.0, -e);
    for (int i = 0; i < 2; i++) {
        x = v[i] * scale;
        t = x * split;
        hi = t - (t - x);
        lo = x - hi;
        x = hi * hi;
        old = sum;
        sum += x;
        c1 += (old - sum) + x;
        x = 2.0 * hi * lo;
        old = sum;
        sum += x;
        c2 += (old - sum) + x;
        c3 += lo * lo;
    }
    double h = sqrt(sum - 1.0 + (c1 + c2 + c3));
    t = h * split;
    hi = t - (t - h);
    lo = h - hi;
    x = -hi * hi;
    old = sum;
    sum += x;
    c1 += (old - sum) + x;
    x = -2.0 * hi * lo;
    old = sum;
    sum += x;
    c2 += (old - sum) + x;
    x = -lo * lo;
    old = sum;
    sum += x;
    c3 += (old - sum) + x;
    x = sum - 1.0 + (c1 + c2 + c3);
    return (h + x / (2.0 * h)) / scale;
}

#define GRAVITY_M_S2 9.80665 /* sitl.airframe.GRAVITY_M_S2 (test_kernel.py holds them equal) */

typedef struct {
    double speed_xy, speed_up, speed_down, accel_xy, accel_z, jerk_xy, jerk_z;
} Limits;

typedef struct {
    double pos_xy_p, vel_xy_p, vel_xy_i, vel_xy_d, vel_xy_imax, pos_z_p, vel_z_p, vel_z_i,
        angle_max_rad, vel_xy_filt_e_hz, vel_xy_filt_d_hz;
} Gains;

static const char *const LIMIT_FIELDS[] = {"speed_xy_m_s", "speed_up_m_s", "speed_down_m_s",
                                           "accel_xy_m_s2", "accel_z_m_s2", "jerk_xy_m_s3",
                                           "jerk_z_m_s3"};
static const char *const GAIN_FIELDS[] = {"pos_xy_p",      "vel_xy_p",         "vel_xy_i",
                                          "vel_xy_d",      "vel_xy_imax",      "pos_z_p",
                                          "vel_z_p",       "vel_z_i",          "angle_max_rad",
                                          "vel_xy_filt_e_hz", "vel_xy_filt_d_hz"};

/* A dataclass's float fields, by name, in the struct's order. */
static int read_fields(PyObject *obj, const char *const *names, int n, double *out)
{
    for (int i = 0; i < n; i++) {
        PyObject *v = PyObject_GetAttrString(obj, names[i]);
        if (v == NULL)
            return -1;
        out[i] = PyFloat_AsDouble(v);
        Py_DECREF(v);
        if (out[i] == -1.0 && PyErr_Occurred())
            return -1;
    }
    return 0;
}

static int read_limits(PyObject *obj, Limits *l)
{
    return read_fields(obj, LIMIT_FIELDS, 7, (double *)l);
}

static int read_double(PyObject *obj, double *out)
{
    *out = PyFloat_AsDouble(obj);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

/* control.sqrt_controller, raising as the Python does */
static double sqrt_ctl(double error, double p, double accel_max)
{
    if (accel_max <= 0.0 || p <= 0.0)
        return error * p;
    double linear = pdiv(accel_max, p * p);
    if (fabs(error) <= linear)
        return error * p;
    return copysign(PSQRT(2.0 * accel_max * (fabs(error) - 0.5 * linear)), error);
}

/* control._approach */
static double approach(double value, double target, double max_step)
{
    if (target > value + max_step)
        return value + max_step;
    if (target < value - max_step)
        return value - max_step;
    return target;
}

/* control.advance_reference: r (9) to out (9); they may be the same. */
static void advance(const double *r, double dt, double *out)
{
    double h = 0.5 * dt * dt;
    double o[9] = {
        r[0] + r[3] * dt + r[6] * h, r[1] + r[4] * dt + r[7] * h, r[2] + r[5] * dt + r[8] * h,
        r[3] + r[6] * dt,            r[4] + r[7] * dt,            r[5] + r[8] * dt,
        r[6],                        r[7],                        r[8],
    };
    memcpy(out, o, sizeof o);
}

/* control._sqrt_vec */
static void sqrt_vec(double x, double y, double p, double lim, double *ox, double *oy)
{
    double n = phypot(x, y);
    if (n <= 1e-12) {
        *ox = *oy = 0.0;
        return;
    }
    double k = pdiv(sqrt_ctl(n, p, lim), n);
    *ox = x * k;
    *oy = y * k;
}

/* control._limit_length */
static void limit_length(double x, double y, double limit, double *ox, double *oy)
{
    double n = phypot(x, y);
    if (n > limit && limit > 0.0) {
        *ox = pdiv(x * limit, n);
        *oy = pdiv(y * limit, n);
        return;
    }
    *ox = x;
    *oy = y;
}

static PyObject *outer_result(PyObject *obj)
{
    if (outer_error) {
        outer_error = 0;
        Py_XDECREF(obj);
        return NULL;
    }
    return obj;
}

static PyObject *reference_like(PyObject *ref, const double *r)
{
    return outer_result(new_tuple((PyObject *)Py_TYPE(ref), r, 9));
}

PyDoc_STRVAR(shape_reference_doc,
"shape_reference(ref, pos_target_ned, vel_target_ned, limits, pos_p, dt_s) -> Reference\n\n"
"sitl.autopilot.control.shape_reference, compiled.");

static PyObject *shape_reference(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "shape_reference() takes 6 arguments");
        return NULL;
    }
    double r[9], pt[3], vt[3], pos_p, dt;
    Limits l;
    int has_pos = args[1] != Py_None;
    if (read_doubles(args[0], r, 9, "ref") < 0 ||
        (has_pos && read_doubles(args[1], pt, 3, "pos_target_ned") < 0) ||
        read_doubles(args[2], vt, 3, "vel_target_ned") < 0 || read_limits(args[3], &l) < 0 ||
        read_double(args[4], &pos_p) < 0 || read_double(args[5], &dt) < 0)
        return NULL;
    double pn = r[0], pe = r[1], pd = r[2], vn = r[3], ve = r[4], vd = r[5], an = r[6],
           ae = r[7], ad = r[8];
    double vtn = vt[0], vte = vt[1], vtd = vt[2];
    double amax_xy = l.accel_xy, amax_z = l.accel_z;
    if (has_pos) {
        double en = pt[0] - pn, ee = pt[1] - pe;
        double dist = phypot(en, ee);
        if (dist > 1e-9) {
            double speed = pdiv(sqrt_ctl(dist, pos_p, 0.7 * amax_xy), dist);
            vtn += en * speed;
            vte += ee * speed;
        }
        vtd += sqrt_ctl(pt[2] - pd, pos_p, 0.7 * amax_z);
    }
    double speed_xy = phypot(vtn, vte);
    if (speed_xy > l.speed_xy) {
        double k = pdiv(l.speed_xy, speed_xy);
        vtn = vtn * k;
        vte = vte * k;
    }
    vtd = pmin(pmax(vtd, -l.speed_up), l.speed_down);
    double kv_xy = pdiv(l.jerk_xy, amax_xy);
    double kv_z = pdiv(l.jerk_z, amax_z);
    double wan = (vtn - vn) * kv_xy, wae = (vte - ve) * kv_xy;
    double acc_xy = phypot(wan, wae);
    if (acc_xy > amax_xy) {
        double k = pdiv(amax_xy, acc_xy);
        wan = wan * k;
        wae = wae * k;
    }
    double wad = pmin(pmax((vtd - vd) * kv_z, -amax_z), amax_z);
    double step_xy = l.jerk_xy * dt;
    an = approach(an, wan, step_xy);
    ae = approach(ae, wae, step_xy);
    ad = approach(ad, wad, l.jerk_z * dt);
    vn += an * dt;
    ve += ae * dt;
    vd += ad * dt;
    double out[9] = {pn + vn * dt, pe + ve * dt, pd + vd * dt, vn, ve, vd, an, ae, ad};
    return reference_like(args[0], out);
}

PyDoc_STRVAR(shape_to_input_doc,
"shape_to_input(ref, target, limits, dt_s) -> Reference\n\n"
"sitl.autopilot.control.shape_to_input, compiled.");

static PyObject *shape_to_input(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "shape_to_input() takes 4 arguments");
        return NULL;
    }
    double r[9], tg[9], fr[9], dt;
    Limits l;
    if (read_doubles(args[0], r, 9, "ref") < 0 || read_doubles(args[1], tg, 9, "target") < 0 ||
        read_limits(args[2], &l) < 0 || read_double(args[3], &dt) < 0)
        return NULL;
    double an = r[6], ae = r[7], ad = r[8];
    advance(r, dt, fr);
    double a_max = l.accel_xy, j_max = l.jerk_xy, cn, ce, wn, we, dan, dae;
    sqrt_vec(tg[0] - fr[0], tg[1] - fr[1], pdiv(0.5 * j_max, a_max), 0.5 * a_max, &cn, &ce);
    limit_length(cn, ce, l.speed_xy, &cn, &ce);
    sqrt_vec(tg[3] + cn - fr[3], tg[4] + ce - fr[4], pdiv(j_max, a_max), j_max, &wn, &we);
    limit_length(wn, we, a_max, &wn, &we);
    limit_length(wn + tg[6] - an, we + tg[7] - ae, j_max * dt, &dan, &dae);
    an = an + dan;
    ae = ae + dae;
    double az_max = l.accel_z, jz_max = l.jerk_z;
    double cd = sqrt_ctl(tg[2] - fr[2], pdiv(0.5 * jz_max, az_max), 0.5 * az_max);
    cd = pmin(pmax(cd, -l.speed_up), l.speed_down);
    double wd = sqrt_ctl(tg[5] + cd - fr[5], pdiv(jz_max, az_max), jz_max);
    wd = pmin(pmax(wd, -az_max), az_max);
    ad = approach(ad, wd + tg[8], jz_max * dt);
    double out[9] = {r[0], r[1], r[2], r[3], r[4], r[5], an, ae, ad};
    advance(out, dt, out);
    return reference_like(args[0], out);
}

/* control._lowpass_alpha */
static double lowpass_alpha(double cutoff_hz, double dt)
{
    if (cutoff_hz <= 0.0)
        return 1.0;
    double rc = pdiv(1.0, 2.0 * Py_MATH_PI * cutoff_hz);
    return pdiv(dt, dt + rc);
}

enum { POS_STATE_N = 11 };

PyDoc_STRVAR(position_control_doc,
"position_control(ref, pos_ned, vel_ned, state, gains, dt_s, limits=None)\n"
"    -> ((an, ae, ad), PositionState)\n\n"
"sitl.autopilot.control.position_control, compiled.");

static PyObject *position_control(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 6 && nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "position_control() takes 6 or 7 arguments");
        return NULL;
    }
    PyObject *state_obj = args[3];
    if (!PyTuple_Check(state_obj) || PyTuple_GET_SIZE(state_obj) != POS_STATE_N + 1) {
        PyErr_SetString(PyExc_TypeError, "state: a PositionState");
        return NULL;
    }
    double r[9], pos[3], vel[3], st[POS_STATE_N], dt;
    Gains g;
    Limits l;
    int has_limits = nargs == 7 && args[6] != Py_None;
    if (read_doubles(args[0], r, 9, "ref") < 0 || read_doubles(args[1], pos, 3, "pos_ned") < 0 ||
        read_doubles(args[2], vel, 3, "vel_ned") < 0 ||
        read_fields(args[4], GAIN_FIELDS, 11, (double *)&g) < 0 ||
        read_double(args[5], &dt) < 0 || (has_limits && read_limits(args[6], &l) < 0))
        return NULL;
    for (int i = 0; i < POS_STATE_N; i++)
        if (read_double(PyTuple_GET_ITEM(state_obj, i), &st[i]) < 0)
            return NULL;
    int primed = PyObject_IsTrue(PyTuple_GET_ITEM(state_obj, POS_STATE_N));
    if (primed < 0)
        return NULL;
    double s_in = st[0], s_ie = st[1], s_id = st[2], s_pen = st[3], s_pee = st[4], s_dn = st[9],
           s_de = st[10];
    double en_pos = r[0] - pos[0], ee_pos = r[1] - pos[1];
    double cn = g.pos_xy_p * en_pos, ce = g.pos_xy_p * ee_pos;
    double cd = g.pos_z_p * (r[2] - pos[2]);
    if (has_limits) {
        double dist = phypot(en_pos, ee_pos);
        if (dist > 1e-9) {
            double speed = sqrt_ctl(dist, g.pos_xy_p, l.accel_xy);
            speed = pmin(speed, l.speed_xy);
            cn = pdiv(en_pos, dist) * speed;
            ce = pdiv(ee_pos, dist) * speed;
        }
        cd = pmin(pmax(cd, -l.speed_up), l.speed_down);
    }
    double vcn = r[3] + cn, vce = r[4] + ce, vcd = r[5] + cd;
    double en = vcn - vel[0], ee = vce - vel[1], ed = vcd - vel[2];
    double dn = 0.0, de = 0.0;
    if (primed) {
        double ke = lowpass_alpha(g.vel_xy_filt_e_hz, dt);
        double kd = lowpass_alpha(g.vel_xy_filt_d_hz, dt);
        en = s_pen + (en - s_pen) * ke;
        ee = s_pee + (ee - s_pee) * ke;
        dn = s_dn + (pdiv(en - s_pen, dt) - s_dn) * kd;
        de = s_de + (pdiv(ee - s_pee, dt) - s_de) * kd;
    }
    double imax = g.vel_xy_imax;
    double i_n = pmin(pmax(s_in + g.vel_xy_i * en * dt, -imax), imax);
    double i_e = pmin(pmax(s_ie + g.vel_xy_i * ee * dt, -imax), imax);
    double i_d = pmin(pmax(s_id + g.vel_z_i * ed * dt, -0.5 * GRAVITY_M_S2), 0.5 * GRAVITY_M_S2);
    double acn = r[6] + g.vel_xy_p * en + i_n + g.vel_xy_d * dn;
    double ace = r[7] + g.vel_xy_p * ee + i_e + g.vel_xy_d * de;
    double acd = r[8] + g.vel_z_p * ed + i_d;
    acd = pmin(pmax(acd, -0.75 * GRAVITY_M_S2), 0.75 * GRAVITY_M_S2);
    double a_xy = phypot(acn, ace);
    double a_xy_max = (GRAVITY_M_S2 - acd) * PTAN(g.angle_max_rad);
    double limit_n = 0.0, limit_e = 0.0;
    if (a_xy > a_xy_max) {
        limit_n = acn;
        limit_e = ace;
        double k = pdiv(a_xy_max, a_xy);
        acn = acn * k;
        ace = ace * k;
        if (phypot(i_n, i_e) > phypot(s_in, s_ie)) {
            i_n = s_in;
            i_e = s_ie;
        }
    }
    if (outer_error)
        return outer_result(NULL);
    double out[POS_STATE_N] = {i_n, i_e, i_d, en, ee, limit_n, limit_e, en_pos, ee_pos, dn, de};
    PyTypeObject *type = Py_TYPE(state_obj);
    PyObject *state = type->tp_alloc(type, POS_STATE_N + 1);
    if (state == NULL)
        return NULL;
    for (int i = 0; i < POS_STATE_N; i++) {
        PyObject *f = PyFloat_FromDouble(out[i]);
        if (f == NULL) {
            Py_DECREF(state);
            return NULL;
        }
        PyTuple_SET_ITEM(state, i, f);
    }
    PyTuple_SET_ITEM(state, POS_STATE_N, Py_NewRef(Py_True));
    return Py_BuildValue("((ddd)N)", acn, ace, acd, state);
}

/* control.quat_from_axes: columns x, y, z to (w, x, y, z) */
static void quat_from_axes(const double *x, const double *y, const double *z, double *q)
{
    double m00 = x[0], m10 = x[1], m20 = x[2];
    double m01 = y[0], m11 = y[1], m21 = y[2];
    double m02 = z[0], m12 = z[1], m22 = z[2];
    double tr = m00 + m11 + m22, s;
    if (tr > 0.0) {
        s = 2.0 * PSQRT(tr + 1.0);
        q[0] = 0.25 * s, q[1] = pdiv(m21 - m12, s), q[2] = pdiv(m02 - m20, s);
        q[3] = pdiv(m10 - m01, s);
    } else if (m00 > m11 && m00 > m22) {
        s = 2.0 * PSQRT(1.0 + m00 - m11 - m22);
        q[0] = pdiv(m21 - m12, s), q[1] = 0.25 * s, q[2] = pdiv(m01 + m10, s);
        q[3] = pdiv(m02 + m20, s);
    } else if (m11 > m22) {
        s = 2.0 * PSQRT(1.0 + m11 - m00 - m22);
        q[0] = pdiv(m02 - m20, s), q[1] = pdiv(m01 + m10, s), q[2] = 0.25 * s;
        q[3] = pdiv(m12 + m21, s);
    } else {
        s = 2.0 * PSQRT(1.0 + m22 - m00 - m11);
        q[0] = pdiv(m10 - m01, s), q[1] = pdiv(m02 + m20, s), q[2] = pdiv(m12 + m21, s);
        q[3] = 0.25 * s;
    }
}

PyDoc_STRVAR(thrust_vector_to_attitude_doc,
"thrust_vector_to_attitude(accel_cmd_ned, yaw_rad, mass_kg) -> ((w, x, y, z), thrust_n)\n\n"
"sitl.autopilot.control.thrust_vector_to_attitude, compiled.");

static PyObject *thrust_vector_to_attitude(PyObject *module, PyObject *const *args,
                                           Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "thrust_vector_to_attitude() takes 3 arguments");
        return NULL;
    }
    double a[3], yaw, mass;
    if (read_doubles(args[0], a, 3, "accel_cmd_ned") < 0 || read_double(args[1], &yaw) < 0 ||
        read_double(args[2], &mass) < 0)
        return NULL;
    double fx = a[0], fy = a[1], fz = a[2] - GRAVITY_M_S2;
    double f = PSQRT(fx * fx + fy * fy + fz * fz);
    double z[3] = {pdiv(-fx, f), pdiv(-fy, f), pdiv(-fz, f)};
    double cx = PCOS(yaw), cy = PSIN(yaw);
    double yx = -z[2] * cy, yy = z[2] * cx, yz = z[0] * cy - z[1] * cx;
    double ny = PSQRT(yx * yx + yy * yy + yz * yz);
    double y[3] = {pdiv(yx, ny), pdiv(yy, ny), pdiv(yz, ny)};
    double x[3] = {y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2],
                   y[0] * z[1] - y[1] * z[0]};
    double q[4];
    quat_from_axes(x, y, z, q);
    if (outer_error)
        return outer_result(NULL);
    return Py_BuildValue("((dddd)d)", q[0], q[1], q[2], q[3], mass * f);
}

PyDoc_STRVAR(hypot_doc, "hypot(a, b) -> math.hypot(a, b), as the outer loop computes it.");

static PyObject *hypot_(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    double a, b;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "hypot() takes 2 arguments");
        return NULL;
    }
    if (read_double(args[0], &a) < 0 || read_double(args[1], &b) < 0)
        return NULL;
    return PyFloat_FromDouble(phypot(a, b));
}

static PyMethodDef methods[] = {
    {"run", (PyCFunction)(void (*)(void))run, METH_FASTCALL, run_doc},
    {"shape_reference", (PyCFunction)(void (*)(void))shape_reference, METH_FASTCALL,
     shape_reference_doc},
    {"shape_to_input", (PyCFunction)(void (*)(void))shape_to_input, METH_FASTCALL,
     shape_to_input_doc},
    {"position_control", (PyCFunction)(void (*)(void))position_control, METH_FASTCALL,
     position_control_doc},
    {"thrust_vector_to_attitude", (PyCFunction)(void (*)(void))thrust_vector_to_attitude,
     METH_FASTCALL, thrust_vector_to_attitude_doc},
    {"hypot", (PyCFunction)(void (*)(void))hypot_, METH_FASTCALL, hypot_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    "sitl._kernel",
    "The vehicle's 400 Hz loop (inner loop and rigid-body step), compiled; see _kernel.c.",
    -1,
    methods,
    NULL,
    NULL,
    NULL,
    NULL,
};

PyMODINIT_FUNC PyInit__kernel(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddObject(m, "GRAVITY_M_S2", PyFloat_FromDouble(GRAVITY_M_S2)) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
