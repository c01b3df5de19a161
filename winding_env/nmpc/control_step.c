/* One control step of winding_env.nmpc.controller.TrackingNMPC on the RTI backend, compiled, for the samples
 * where every Gauss-Newton step takes the unconstrained minimiser (most of them).
 *
 * The same values as TrackingNMPC.solve -> RtiBackend.solve -> RtiBackend._unconstrained_steps: the parameter
 * vector (the horizon's references, M(q0) and h(q0, qd0) from pinocchio's crba and nonLinearEffects, q0, the
 * previous command), the shifted warm start, the backend's input buffers, the compiled unconstrained
 * minimiser called through its CasADi buffer (the same object the backend calls), its step test, and the
 * outputs the backend and the controller keep (the plan, the zero multipliers). Only copies, comparisons and
 * the maximum of absolute differences happen here: no arithmetic whose rounding could differ.
 *
 * Where the Python path would take another branch (a state or parameter that is not finite, or whose sum could
 * overflow; a Gauss-Newton step that needs the QP; a KKT residual over the tolerance), this returns None with
 * nothing committed: the controller then runs its Python path from the start, which takes that branch with the
 * same values (everything written here before is written again there, the same).
 *
 * context(controller, backend) -> capsule
 *   controller: (params, offsets, x0, plan, crba, nonlinear_effects, model, data); offsets: the start of
 *     q0, u_prev, p_ref, h, M, q_ref, z_ref in params (-1: not in the layout);
 *   backend: (u_in, p_in, lx_in, la_in, force_qp, x_out, lx_out, la_out, metric, unc_u, unc_x, unc_inside,
 *     unc_res, unc_eval, gn_iterations, gn_step_tol, kkt_tol).
 *   Every array a writable C-contiguous float64 array, held (and kept from being resized) by the capsule.
 * unconstrained(context, q0, qd0, u_prev, p_ref, q_ref, z_ref, plan_index) -> elapsed seconds, or None
 *   q0, qd0, u_prev: float64 arrays of 6; p_ref (N x 3), q_ref (N x 6), z_ref (N x 3): C-contiguous float64
 *   (q_ref and z_ref None without a pose-aware layout). On success the plan (N x 6) holds the solution.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>
#include <time.h>

#define NQ 6
/* Below this magnitude no sum of the parameter vector can overflow, in any order: the finiteness of the
 * Python path's sums is then that of the elements. */
#define SAFE_MAGNITUDE 1e300

enum { PARAMS, X0, PLAN, U_IN, P_IN, LX_IN, LA_IN, FORCE_QP, X_OUT, LX_OUT, LA_OUT, METRIC, UNC_U, UNC_X,
       UNC_INSIDE, UNC_RES, N_ARRAYS };

typedef struct {
    Py_buffer views[N_ARRAYS];
    double *a[N_ARRAYS];
    Py_ssize_t n[N_ARRAYS];
    int held;
    Py_ssize_t q0, u_prev, p_ref, h, m, q_ref, z_ref;
    PyObject *crba, *nle, *model, *data, *unc_eval;
    int gn_iterations;
    double gn_step_tol, kkt_tol;
} Context;

static const char *CAPSULE = "winding_env.nmpc.control_step.Context";

static void free_context(PyObject *capsule)
{
    Context *c = PyCapsule_GetPointer(capsule, CAPSULE);
    if (c == NULL)
        return;
    for (int i = 0; i < c->held; i++)
        PyBuffer_Release(&c->views[i]);
    Py_XDECREF(c->crba);
    Py_XDECREF(c->nle);
    Py_XDECREF(c->model);
    Py_XDECREF(c->data);
    Py_XDECREF(c->unc_eval);
    PyMem_Free(c);
}

static int hold(Context *c, int i, PyObject *obj, const char *what)
{
    Py_buffer *v = &c->views[i];
    if (PyObject_GetBuffer(obj, v, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0)
        return -1;
    c->held = i + 1;
    if (v->format == NULL || strcmp(v->format, "d") != 0) {
        PyErr_Format(PyExc_TypeError, "context: %s must be a float64 array", what);
        return -1;
    }
    c->a[i] = (double *)v->buf;
    c->n[i] = v->len / (Py_ssize_t)sizeof(double);
    return 0;
}

static PyObject *context(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *ctrl, *back;
    if (!PyArg_ParseTuple(args, "O!O!", &PyTuple_Type, &ctrl, &PyTuple_Type, &back))
        return NULL;
    PyObject *params, *offsets, *x0, *plan, *crba, *nle, *model, *data;
    if (!PyArg_ParseTuple(ctrl, "OO!OOOOOO;controller: (params, offsets, x0, plan, crba, nonlinear_effects, model, data)",
                          &params, &PyTuple_Type, &offsets, &x0, &plan, &crba, &nle, &model, &data))
        return NULL;
    PyObject *arr[N_ARRAYS], *unc_eval;
    int gn_iterations;
    double gn_step_tol, kkt_tol;
    if (!PyArg_ParseTuple(back, "OOOOOOOOOOOOOOidd;backend: (u_in, p_in, lx_in, la_in, force_qp, x_out, lx_out, "
                          "la_out, metric, unc_u, unc_x, unc_inside, unc_res, unc_eval, gn_iterations, gn_step_tol, "
                          "kkt_tol)",
                          &arr[U_IN], &arr[P_IN], &arr[LX_IN], &arr[LA_IN], &arr[FORCE_QP], &arr[X_OUT],
                          &arr[LX_OUT], &arr[LA_OUT], &arr[METRIC], &arr[UNC_U], &arr[UNC_X], &arr[UNC_INSIDE],
                          &arr[UNC_RES], &unc_eval, &gn_iterations, &gn_step_tol, &kkt_tol))
        return NULL;
    arr[PARAMS] = params;
    arr[X0] = x0;
    arr[PLAN] = plan;
    Context *c = PyMem_Calloc(1, sizeof(Context));
    if (c == NULL)
        return PyErr_NoMemory();
    PyObject *capsule = PyCapsule_New(c, CAPSULE, free_context);
    if (capsule == NULL) {
        PyMem_Free(c);
        return NULL;
    }
    static const char *names[N_ARRAYS] = {"params", "x0", "plan", "u_in", "p_in", "lx_in", "la_in", "force_qp",
                                          "x_out", "lx_out", "la_out", "metric", "unc_u", "unc_x", "unc_inside",
                                          "unc_res"};
    for (int i = 0; i < N_ARRAYS; i++)
        if (hold(c, i, arr[i], names[i]))
            goto fail;
    if (!PyArg_ParseTuple(offsets, "nnnnnnn;offsets: (q0, u_prev, p_ref, h, M, q_ref, z_ref)", &c->q0, &c->u_prev,
                          &c->p_ref, &c->h, &c->m, &c->q_ref, &c->z_ref))
        goto fail;
    Py_ssize_t nx = c->n[X0], np_ = c->n[PARAMS];
    int sizes_ok = nx > 0 && nx % NQ == 0 && c->n[PLAN] == nx && c->n[U_IN] == nx && c->n[X_OUT] == nx
                   && c->n[LX_IN] == nx && c->n[LX_OUT] == nx && c->n[UNC_U] == nx && c->n[UNC_X] == nx
                   && c->n[P_IN] == np_ && c->n[LA_IN] == c->n[LA_OUT] && c->n[FORCE_QP] == 1 && c->n[METRIC] == 1
                   && c->n[UNC_INSIDE] == 1 && c->n[UNC_RES] == 1 && gn_iterations >= 1;
    Py_ssize_t horizon = nx / NQ;
    Py_ssize_t ends[] = {c->q0 + NQ, c->u_prev + NQ, c->p_ref + 3 * horizon, c->h + NQ, c->m + NQ * NQ,
                         c->q_ref < 0 ? 0 : c->q_ref + NQ * horizon, c->z_ref < 0 ? 0 : c->z_ref + 3 * horizon};
    Py_ssize_t starts[] = {c->q0, c->u_prev, c->p_ref, c->h, c->m};
    for (size_t i = 0; i < sizeof ends / sizeof ends[0]; i++)
        sizes_ok &= ends[i] <= np_;
    for (size_t i = 0; i < sizeof starts / sizeof starts[0]; i++)
        sizes_ok &= starts[i] >= 0;
    sizes_ok &= (c->q_ref < 0) == (c->z_ref < 0);
    if (!sizes_ok) {
        PyErr_SetString(PyExc_ValueError, "context: the arrays' sizes or the offsets do not fit together");
        goto fail;
    }
    if (!PyCallable_Check(crba) || !PyCallable_Check(nle) || !PyCallable_Check(unc_eval)) {
        PyErr_SetString(PyExc_TypeError, "context: crba, nonlinear_effects and unc_eval must be callable");
        goto fail;
    }
    c->crba = crba, c->nle = nle, c->model = model, c->data = data, c->unc_eval = unc_eval;
    Py_INCREF(crba), Py_INCREF(nle), Py_INCREF(model), Py_INCREF(data), Py_INCREF(unc_eval);
    c->gn_iterations = gn_iterations, c->gn_step_tol = gn_step_tol, c->kkt_tol = kkt_tol;
    return capsule;
fail:
    Py_DECREF(capsule);
    return NULL;
}

/* A C-contiguous float64 buffer of exactly n doubles (read-only is fine), or 0 with no exception. */
static int input(PyObject *obj, Py_buffer *view, Py_ssize_t n)
{
    if (!PyObject_CheckBuffer(obj) || PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
        PyErr_Clear();
        return 0;
    }
    if (view->format == NULL || strcmp(view->format, "d") != 0 || view->len != n * (Py_ssize_t)sizeof(double)) {
        PyBuffer_Release(view);
        return 0;
    }
    return 1;
}

/* Every value finite and small enough that no sum of them overflows. */
static int tame(const double *v, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++)
        if (!(fabs(v[i]) <= SAFE_MAGNITUDE))
            return 0;
    return 1;
}

/* The entries (i, j) of a 6 x 6 float64 matrix of any strides. */
static int matrix(PyObject *obj, double *out)
{
    Py_buffer v;
    if (PyObject_GetBuffer(obj, &v, PyBUF_STRIDES | PyBUF_FORMAT) != 0)
        return -1;
    int ok = v.ndim == 2 && v.shape[0] == NQ && v.shape[1] == NQ && v.format != NULL && strcmp(v.format, "d") == 0;
    if (ok)
        for (int i = 0; i < NQ; i++)
            for (int j = 0; j < NQ; j++)
                memcpy(&out[i * NQ + j], (char *)v.buf + i * v.strides[0] + j * v.strides[1], sizeof(double));
    PyBuffer_Release(&v);
    if (!ok)
        PyErr_SetString(PyExc_ValueError, "crba: expected a 6 x 6 float64 matrix");
    return ok ? 0 : -1;
}

static int vector(PyObject *obj, double *out)
{
    Py_buffer v;
    if (PyObject_GetBuffer(obj, &v, PyBUF_STRIDES | PyBUF_FORMAT) != 0)
        return -1;
    int ok = v.ndim == 1 && v.shape[0] == NQ && v.format != NULL && strcmp(v.format, "d") == 0;
    if (ok)
        for (int i = 0; i < NQ; i++)
            memcpy(&out[i], (char *)v.buf + i * v.strides[0], sizeof(double));
    PyBuffer_Release(&v);
    if (!ok)
        PyErr_SetString(PyExc_ValueError, "nonLinearEffects: expected 6 float64 values");
    return ok ? 0 : -1;
}

static double seconds(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);  /* time.perf_counter's clock */
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static PyObject *unconstrained(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *capsule, *q0_o, *qd0_o, *u_prev_o, *p_ref_o, *q_ref_o, *z_ref_o;
    Py_ssize_t plan_index;
    if (!PyArg_ParseTuple(args, "OOOOOOOn", &capsule, &q0_o, &qd0_o, &u_prev_o, &p_ref_o, &q_ref_o, &z_ref_o,
                          &plan_index))
        return NULL;
    Context *c = PyCapsule_GetPointer(capsule, CAPSULE);
    if (c == NULL)
        return NULL;
    Py_ssize_t nx = c->n[X0], n = nx / NQ, np_ = c->n[PARAMS];
    int pose = c->q_ref >= 0;
    if (plan_index < 0 || plan_index >= n || pose != (q_ref_o != Py_None) || pose != (z_ref_o != Py_None))
        Py_RETURN_NONE;
    Py_buffer in[6];
    int got = 0;
    PyObject *objs[6] = {q0_o, qd0_o, u_prev_o, p_ref_o, q_ref_o, z_ref_o};
    Py_ssize_t sizes[6] = {NQ, NQ, NQ, 3 * n, NQ * n, 3 * n};
    for (; got < (pose ? 6 : 4); got++)
        if (!input(objs[got], &in[got], sizes[got]))
            break;
    PyObject *result = Py_None;
    double *p = c->a[PARAMS], *q0 = in[0].buf, *qd0 = in[1].buf;
    if (got < (pose ? 6 : 4) || !tame(q0, NQ) || !tame(qd0, NQ))
        goto done;  /* not float64 inputs, or the non-finite branch: the Python path */
    if (pose) {
        memcpy(p + c->q_ref, in[4].buf, NQ * n * sizeof(double));
        memcpy(p + c->z_ref, in[5].buf, 3 * n * sizeof(double));
    }
    /* M: crba's upper triangle, mirrored; h. */
    PyObject *m_o = PyObject_CallFunctionObjArgs(c->crba, c->model, c->data, q0_o, NULL);
    double m[NQ * NQ], h[NQ];
    int bad = m_o == NULL || matrix(m_o, m);
    Py_XDECREF(m_o);
    if (bad) {
        result = NULL;
        goto done;
    }
    PyObject *h_o = PyObject_CallFunctionObjArgs(c->nle, c->model, c->data, q0_o, qd0_o, NULL);
    bad = h_o == NULL || vector(h_o, h);
    Py_XDECREF(h_o);
    if (bad) {
        result = NULL;
        goto done;
    }
    for (int i = 0; i < NQ; i++)
        for (int j = 0; j < NQ; j++)
            p[c->m + i * NQ + j] = i <= j ? m[i * NQ + j] : m[j * NQ + i];
    memcpy(p + c->h, h, sizeof h);
    memcpy(p + c->q0, q0, NQ * sizeof(double));
    memcpy(p + c->u_prev, in[2].buf, NQ * sizeof(double));
    memcpy(p + c->p_ref, in[3].buf, 3 * n * sizeof(double));
    /* The previous plan shifted by plan_index + 1, its last input held. */
    double *x0 = c->a[X0], *plan = c->a[PLAN];
    Py_ssize_t kept = n - plan_index - 1;
    memmove(x0, plan + (plan_index + 1) * NQ, kept * NQ * sizeof(double));
    for (Py_ssize_t r = kept; r < n; r++)
        memcpy(x0 + r * NQ, plan + (n - 1) * NQ, NQ * sizeof(double));
    /* The backend: its inputs, then the unconstrained steps. */
    double *u_in = c->a[U_IN], *x_out = c->a[X_OUT], *metric = c->a[METRIC];
    memcpy(u_in, x0, nx * sizeof(double));
    memcpy(c->a[P_IN], p, np_ * sizeof(double));
    for (Py_ssize_t i = 0; i < nx; i++)
        x_out[i] = NAN;
    metric[0] = NAN;
    double start = seconds();
    if (!tame(p, np_) || !tame(x0, nx) || c->a[FORCE_QP][0] != 0.0)
        goto done;
    double *u = c->a[UNC_U], *x = c->a[UNC_X];
    memcpy(u, u_in, nx * sizeof(double));
    for (int it = 0; it < c->gn_iterations; it++) {
        PyObject *r = PyObject_CallNoArgs(c->unc_eval);
        if (r == NULL) {
            PyErr_Clear();  /* CasADi raised: the Python path meets it again and counts it */
            goto done;
        }
        Py_DECREF(r);
        if (c->a[UNC_INSIDE][0] != 1.0 || !tame(x, nx))
            goto done;  /* this step needs the QP */
        if (it + 1 == c->gn_iterations)
            break;
        double step = 0.0;
        for (Py_ssize_t i = 0; i < nx; i++) {
            double d = fabs(x[i] - u[i]);
            if (d > step)
                step = d;
        }
        if (!(step > c->gn_step_tol))
            break;
        memcpy(u, x, nx * sizeof(double));
    }
    double elapsed = seconds() - start;
    double kkt = c->a[UNC_RES][0];
    if (!(kkt <= c->kkt_tol))
        goto done;  /* a failed solve: the Python path handles it */
    /* Commit: the backend's outputs and warm start, the controller's plan. */
    memcpy(x_out, x, nx * sizeof(double));
    memset(c->a[LX_OUT], 0, nx * sizeof(double));
    memset(c->a[LA_OUT], 0, c->n[LA_OUT] * sizeof(double));
    metric[0] = kkt;
    memset(c->a[LX_IN], 0, nx * sizeof(double));
    memset(c->a[LA_IN], 0, c->n[LA_IN] * sizeof(double));
    memcpy(plan, x, nx * sizeof(double));
    result = PyFloat_FromDouble(elapsed);
done:
    for (int i = 0; i < got; i++)
        PyBuffer_Release(&in[i]);
    if (result == Py_None)
        Py_INCREF(result);
    return result;
}

static PyMethodDef methods[] = {
    {"context", context, METH_VARARGS, "What stays fixed while a controller lives (see the source's header)."},
    {"unconstrained", unconstrained, METH_VARARGS, "One unconstrained control step (see the source's header)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "control_step", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit_control_step(void) { return PyModule_Create(&module); }
