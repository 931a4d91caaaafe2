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

static PyMethodDef methods[] = {
    {"run", (PyCFunction)(void (*)(void))run, METH_FASTCALL, run_doc},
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
    return PyModule_Create(&module);
}
