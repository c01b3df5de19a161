/* The substeps of one control period of winding_env.plant.PybulletPlant.step, compiled.
 *
 * The same calls as the Python loop of the plant, in the same order and with the same arguments
 * (pinocchio's computeGeneralizedGravity, PyBullet's setJointMotorControlArray, applyExternalForce,
 * stepSimulation and getJointStates, all called through their Python objects), and the servo law
 * evaluated with the same double operations in the same order: built without floating-point
 * contraction (-ffp-contract=off) and without -ffast-math, the results are IEEE-identical to the
 * Python floats of winding_env/plant.py.
 *
 * substeps(plant, u, kp, ki, viscous, force_args, q, qd, integral, out) -> saturated
 *
 * plant: (n, dt, -tau_max, tau_max, qd_max, qd_sat, gravity, model, data, set_torques, set_args, set_kwargs,
 *         apply_force, step_sim, step_args, joint_states, state_args): what stays fixed while the plant's
 *         physics server lives (set_kwargs: a dict that receives "forces" for each call);
 * u: the command; kp, ki: the servo gains; viscous: the viscous friction coefficients or None; force_args: the arguments of
 * applyExternalForce, or None when no load is applied; q, qd, integral: the state before the control
 * period (6 floats each; every vector of 6 may be a float64 array or a sequence of numbers); out: a
 * writable C-contiguous float64 array of 4 x 6 that receives q, qd, tau and the integral after it (its
 * first row is also the configuration of each gravity evaluation). tau: the last physics step's clipped
 * servo torques. saturated: as in the Python loop.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define NJ 6

/* n doubles out of a float64 buffer or a sequence of numbers. */
static int read_doubles(PyObject *obj, double *out, const char *what)
{
    Py_buffer view;
    if (PyObject_CheckBuffer(obj) && PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
        int ok = view.len == (Py_ssize_t)(NJ * sizeof(double)) && view.format != NULL
                 && strcmp(view.format, "d") == 0;
        if (ok)
            memcpy(out, view.buf, NJ * sizeof(double));
        PyBuffer_Release(&view);
        if (ok)
            return 0;
    }
    PyErr_Clear();
    PyObject *seq = PySequence_Fast(obj, what);
    if (seq == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != NJ) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s: expected %d values", what, NJ);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (int j = 0; j < NJ; j++) {
        out[j] = PyFloat_AsDouble(items[j]);
        if (out[j] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    return 0;
}

static PyObject *list_of(const double *v)
{
    PyObject *list = PyList_New(NJ);
    if (list == NULL)
        return NULL;
    for (int j = 0; j < NJ; j++) {
        PyObject *f = PyFloat_FromDouble(v[j]);
        if (f == NULL) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SET_ITEM(list, j, f);
    }
    return list;
}

/* Positions and velocities out of getJointStates' list of (position, velocity, reactions, torque). */
static int read_states(PyObject *states, double *q, double *qd)
{
    PyObject *seq = PySequence_Fast(states, "getJointStates");
    if (seq == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != NJ) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "getJointStates: expected 6 joint states");
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (int j = 0; j < NJ; j++) {
        PyObject *s = items[j];
        if (!PyTuple_Check(s) || PyTuple_GET_SIZE(s) < 2) {
            Py_DECREF(seq);
            PyErr_SetString(PyExc_ValueError, "getJointStates: a joint state is not a tuple");
            return -1;
        }
        q[j] = PyFloat_AsDouble(PyTuple_GET_ITEM(s, 0));
        qd[j] = PyFloat_AsDouble(PyTuple_GET_ITEM(s, 1));
    }
    Py_DECREF(seq);
    return PyErr_Occurred() ? -1 : 0;
}

static PyObject *substeps(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *plant, *u_o, *kp_o, *ki_o, *visc_o, *force_args, *q0_o, *qd0_o, *int0_o, *out_o;
    if (!PyArg_ParseTuple(args, "O!OOOOOOOOO", &PyTuple_Type, &plant, &u_o, &kp_o, &ki_o, &visc_o, &force_args,
                          &q0_o, &qd0_o, &int0_o, &out_o))
        return NULL;
    int n;
    double dt;
    PyObject *lo_o, *hi_o, *qdmax_o, *qdsat_o, *gravity, *model, *data, *set_torques, *set_args;
    PyObject *set_kwargs, *apply_force, *step_sim, *step_args, *joint_states, *state_args;
    if (!PyArg_ParseTuple(plant, "idOOOOOOOOO!O!OOO!OO!;plant: (n, dt, -tau_max, tau_max, qd_max, qd_sat, gravity, "
                          "model, data, set_torques, set_args, set_kwargs, apply_force, step_sim, step_args, "
                          "joint_states, state_args)",
                          &n, &dt, &lo_o, &hi_o, &qdmax_o, &qdsat_o, &gravity, &model, &data,
                          &set_torques, &PyTuple_Type, &set_args, &PyDict_Type, &set_kwargs, &apply_force, &step_sim,
                          &PyTuple_Type, &step_args, &joint_states, &PyTuple_Type, &state_args))
        return NULL;
    int loaded = force_args != Py_None;
    if (loaded && !PyTuple_Check(force_args)) {
        PyErr_SetString(PyExc_TypeError, "substeps: force_args must be a tuple or None");
        return NULL;
    }
    double u[NJ], v[NJ], integral[NJ], kp[NJ], ki[NJ], lo[NJ], hi[NJ], visc[NJ], qdmax[NJ], qdsat[NJ];
    double g[NJ], tau[NJ] = {0.0}, applied[NJ], qs[NJ];
    int viscous = visc_o != Py_None;
    if (read_doubles(u_o, u, "u") || read_doubles(qd0_o, v, "qd") || read_doubles(int0_o, integral, "integral")
        || read_doubles(kp_o, kp, "kp") || read_doubles(ki_o, ki, "ki") || read_doubles(lo_o, lo, "-tau_max")
        || read_doubles(hi_o, hi, "tau_max") || read_doubles(qdmax_o, qdmax, "qd_max")
        || read_doubles(qdsat_o, qdsat, "qd_sat") || (viscous && read_doubles(visc_o, visc, "viscous")))
        return NULL;
    /* out: 4 x 6 float64, rows q (also the configuration of each gravity evaluation), qd, tau, integral. */
    Py_buffer ov;
    if (PyObject_GetBuffer(out_o, &ov, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0)
        return NULL;
    if (ov.len != (Py_ssize_t)(4 * NJ * sizeof(double)) || ov.format == NULL || strcmp(ov.format, "d") != 0) {
        PyBuffer_Release(&ov);
        PyErr_SetString(PyExc_ValueError, "substeps: out must be a writable C-contiguous float64 array of 4 x 6");
        return NULL;
    }
    double *q = (double *)ov.buf;
    if (read_doubles(q0_o, q, "q")) {
        PyBuffer_Release(&ov);
        return NULL;
    }
    int saturated = 0;
    for (int j = 0; j < NJ; j++)
        if (fabs(u[j]) >= qdsat[j])  /* the command at a joint-velocity limit (a NaN is not) */
            saturated = 1;
    /* q as the float64 array of 6 that gravity reads: the first row of out. */
    PyObject *q_row = PySequence_GetItem(out_o, 0);
    PyObject *grav_args = q_row == NULL ? NULL : PyTuple_Pack(3, model, data, q_row);
    Py_XDECREF(q_row);
    if (grav_args == NULL) {
        PyBuffer_Release(&ov);
        return NULL;
    }
    for (int s = 0; s < n; s++) {
        PyObject *gr = PyObject_Call(gravity, grav_args, NULL);
        if (gr == NULL)
            goto fail;
        int bad = read_doubles(gr, g, "gravity");
        Py_DECREF(gr);
        if (bad)
            goto fail;
        int clipped = 0;
        for (int j = 0; j < NJ; j++) {
            double ei = u[j] - v[j];
            double ii = integral[j] + ei * dt;
            double raw = g[j] + kp[j] * ei + ki[j] * ii;
            /* = min(max(raw, -tau_max), tau_max): a NaN passes through and counts as clipped. */
            double ti = raw > hi[j] ? hi[j] : raw < lo[j] ? lo[j] : raw;
            if (ti != raw)
                clipped = 1;
            integral[j] = ii;
            tau[j] = ti;
        }
        if (clipped) {
            saturated = 1;
            /* Anti-windup: do not integrate while the output is clipped. */
            for (int j = 0; j < NJ; j++)
                integral[j] = integral[j] - (u[j] - v[j]) * dt;
        }
        for (int j = 0; j < NJ; j++)
            applied[j] = viscous ? tau[j] - visc[j] * v[j] : tau[j];
        PyObject *forces = list_of(applied);
        if (forces == NULL)
            goto fail;
        int set = PyDict_SetItemString(set_kwargs, "forces", forces);
        Py_DECREF(forces);
        if (set)
            goto fail;
        PyObject *r = PyObject_Call(set_torques, set_args, set_kwargs);
        if (r == NULL)
            goto fail;
        Py_DECREF(r);
        if (loaded) {
            r = PyObject_Call(apply_force, force_args, NULL);
            if (r == NULL)
                goto fail;
            Py_DECREF(r);
        }
        r = PyObject_Call(step_sim, step_args, NULL);
        if (r == NULL)
            goto fail;
        Py_DECREF(r);
        r = PyObject_Call(joint_states, state_args, NULL);
        if (r == NULL)
            goto fail;
        bad = read_states(r, qs, v);
        Py_DECREF(r);
        if (bad)
            goto fail;
        memcpy(q, qs, sizeof qs);
        if (!saturated)
            for (int j = 0; j < NJ; j++)
                if (fabs(v[j]) >= qdmax[j])
                    saturated = 1;
    }
    Py_DECREF(grav_args);
    PyDict_DelItemString(set_kwargs, "forces");
    PyErr_Clear();
    memcpy(q + NJ, v, sizeof v);
    memcpy(q + 2 * NJ, tau, sizeof tau);
    memcpy(q + 3 * NJ, integral, sizeof integral);
    PyBuffer_Release(&ov);
    return PyBool_FromLong(saturated);
fail:
    Py_DECREF(grav_args);
    PyBuffer_Release(&ov);
    return NULL;
}

static PyMethodDef methods[] = {
    {"substeps", substeps, METH_VARARGS, "The physics steps of one control period (see the source's header)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "servo_step", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit_servo_step(void) { return PyModule_Create(&module); }
