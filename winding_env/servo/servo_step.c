/* The substeps of one control period of winding_env.plant.PybulletPlant.step, compiled, and the rollout's loop of
 * control steps around them.
 *
 * The same simulator commands as the Python loop of the plant, in the same order and with the same
 * values (pinocchio's computeGeneralizedGravity; PyBullet's setJointMotorControlArray, applyExternalForce,
 * stepSimulation and getJointStates), and the servo law evaluated with the same double operations in the
 * same order: built without floating-point contraction (-ffp-contract=off) and without -ffast-math, the
 * results are IEEE-identical to the Python floats of winding_env/plant.py.
 *
 * PyBullet's four calls go one of two ways:
 * - through PyBullet's C API (the b3 functions its shared object exports), on the client handle of the
 *   plant's own connection: the commands PyBullet's Python functions build and submit, without their
 *   argument parsing and the tuples of their results (see attach below);
 * - or through their Python objects, where the C API could not be attached.
 *
 * bind(library, connect_value, clients_value, clients_size, error) -> None
 *   Resolves the C API in PyBullet's loaded shared object `library`; `error` (pybullet.error) is raised where
 *   PyBullet's functions would raise it (a client that is not connected, a failed request). connect_value and
 *   clients_value are the symbol-table values of b3ConnectPhysicsDirect (exported) and of pybullet.c's table of client handles
 *   (sPhysicsClients1, not exported), clients_size that table's size in bytes: the table's address is
 *   that of b3ConnectPhysicsDirect moved by the difference of the two values.
 * attach(client, body, joints, dofs, torque_mode) -> (api, q, qd)
 *   The handle of PyBullet client `client` for the plant's body, its joint indices and their velocity
 *   indices (getJointInfo's uIndex, what setJointMotorControlArray addresses), and the joint states it
 *   reads through the C API (to compare with getJointStates before it is used).
 *
 * physics_calls(api, n, torques, force, position, link, flags) -> None
 *   PyBullet's four calls of n physics steps through the C API, nothing else (the plant's floor).
 * frame(api, link, position, rotation) -> None
 *   The link frame of getLinkState(..., computeForwardKinematics=True) through the C API (see its definition).
 * repetition(plant, servo, controller, logs, k0, n_steps, p_ref, abort_error) -> (done, checked, u_prev)
 *   The rollout's control steps without the Python between them (see its definition).
 * substeps(plant, u, kp, ki, viscous, force_args, q, qd, integral, out) -> (saturated, tame)
 *
 * plant: (n, dt, -tau_max, tau_max, qd_max, qd_sat, gravity, model, data, set_torques, set_args, set_kwargs,
 *         apply_force, step_sim, step_args, joint_states, state_args, api): what stays fixed while the plant's
 *         physics server lives (set_kwargs: a dict that receives "forces" for each call; api: attach's
 *         handle, or None for the Python objects);
 * u: the command; kp, ki: the servo gains; viscous: the viscous friction coefficients or None; force_args: the arguments of
 * applyExternalForce, or None when no load is applied; q, qd, integral: the state before the control
 * period (6 floats each; every vector of 6 may be a float64 array or a sequence of numbers); out: a
 * writable C-contiguous float64 array of 4 x 6 that receives q, qd, tau and the integral after it (its
 * first row is also the configuration of each gravity evaluation). tau: the last physics step's clipped
 * servo torques. saturated: as in the Python loop; tame: every value of q and qd after it at most 1e300 in magnitude
 * (so that their sums are finite).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>
#include <dlfcn.h>

#define NJ 6

/* n doubles out of a float64 buffer or a sequence of numbers (as PyBullet reads them: PyFloat_AsDouble). */
static int read_values(PyObject *obj, double *out, Py_ssize_t n, const char *what)
{
    Py_buffer view;
    if (PyObject_CheckBuffer(obj) && PyObject_GetBuffer(obj, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
        int ok = view.len == n * (Py_ssize_t)sizeof(double) && view.format != NULL && strcmp(view.format, "d") == 0;
        if (ok)
            memcpy(out, view.buf, n * sizeof(double));
        PyBuffer_Release(&view);
        if (ok)
            return 0;
    }
    PyErr_Clear();
    PyObject *seq = PySequence_Fast(obj, what);
    if (seq == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s: expected %zd values", what, n);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (Py_ssize_t j = 0; j < n; j++) {
        out[j] = PyFloat_AsDouble(items[j]);
        if (out[j] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    return 0;
}

/* One value per joint, or the 3 of a vector. */
static int read_doubles(PyObject *obj, double *out, const char *what) { return read_values(obj, out, NJ, what); }
static int read_vector3(PyObject *obj, double *out, const char *what) { return read_values(obj, out, 3, what); }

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


/* PyBullet's C API: the few declarations used here (examples/SharedMemory/PhysicsClientC_API.h). */
typedef struct b3Client_ *b3Client;
typedef struct b3Command_ *b3Command;
typedef struct b3Status_ *b3Status;
struct b3JointSensorState {
    double m_jointPosition;
    double m_jointVelocity;
    double m_jointForceTorque[6];
    double m_jointMotorTorque;
};
struct b3LinkState {
    double m_worldPosition[3];
    double m_worldOrientation[4];
    double m_localInertialPosition[3];
    double m_localInertialOrientation[4];
    double m_worldLinkFramePosition[3];
    double m_worldLinkFrameOrientation[4];
    double m_worldLinearVelocity[3];
    double m_worldAngularVelocity[3];
    double m_worldAABBMin[3];
    double m_worldAABBMax[3];
};
static struct {
    PyObject *error;  /* pybullet.error: what PyBullet's Python functions raise, raised here for the same failures */
    b3Client *clients;  /* pybullet.c's handle of each client id */
    int n_clients;
    int (*can_submit)(b3Client);
    b3Status (*submit)(b3Client, b3Command);
    int (*status_type)(b3Status);
    b3Command (*step_init)(b3Client);
    b3Command (*control_init)(b3Client, int, int);
    int (*set_torque)(b3Command, int, double);
    b3Command (*force_init)(b3Client);
    void (*force)(b3Command, int, int, const double *, const double *, int);
    b3Command (*state_init)(b3Client, int);
    int (*joint_state)(b3Client, b3Status, int, struct b3JointSensorState *);
    int (*compute_kinematics)(b3Command, int);
    int (*link_state)(b3Client, b3Status, int, struct b3LinkState *);
} b3;

/* attach's handle: one plant's client, body and joints. */
typedef struct {
    int client, body, torque_mode, state_done;
    int joints[NJ], dofs[NJ];
    b3Client handle;
} Api;

static const char *API_CAPSULE = "winding_env.servo.Api";

static PyObject *bind(PyObject *self, PyObject *args)
{
    (void)self;
    const char *library;
    unsigned long long connect_value, clients_value, clients_size;
    PyObject *error;
    if (!PyArg_ParseTuple(args, "sKKKO", &library, &connect_value, &clients_value, &clients_size, &error))
        return NULL;
    if (!PyExceptionClass_Check(error)) {
        PyErr_SetString(PyExc_TypeError, "bind: error must be an exception class (pybullet.error)");
        return NULL;
    }
    void *lib = dlopen(library, RTLD_NOW | RTLD_NOLOAD);  /* the module Python loaded, not a second copy */
    if (lib == NULL) {
        PyErr_Format(PyExc_RuntimeError, "PyBullet's shared object is not loaded: %s", dlerror());
        return NULL;
    }
    char *connect = (char *)dlsym(lib, "b3ConnectPhysicsDirect");
    struct { void **slot; const char *name; } fns[] = {
        {(void **)&b3.can_submit, "b3CanSubmitCommand"},
        {(void **)&b3.submit, "b3SubmitClientCommandAndWaitStatus"},
        {(void **)&b3.status_type, "b3GetStatusType"},
        {(void **)&b3.step_init, "b3InitStepSimulationCommand"},
        {(void **)&b3.control_init, "b3JointControlCommandInit2"},
        {(void **)&b3.set_torque, "b3JointControlSetDesiredForceTorque"},
        {(void **)&b3.force_init, "b3ApplyExternalForceCommandInit"},
        {(void **)&b3.force, "b3ApplyExternalForce"},
        {(void **)&b3.state_init, "b3RequestActualStateCommandInit"},
        {(void **)&b3.joint_state, "b3GetJointState"},
        {(void **)&b3.compute_kinematics, "b3RequestActualStateCommandComputeForwardKinematics"},
        {(void **)&b3.link_state, "b3GetLinkState"},
    };
    int missing = connect == NULL;
    for (size_t i = 0; i < sizeof fns / sizeof fns[0]; i++) {
        *fns[i].slot = dlsym(lib, fns[i].name);
        missing |= *fns[i].slot == NULL;
    }
    dlclose(lib);  /* drops the reference NOLOAD took; the module stays loaded */
    if (missing) {
        b3.clients = NULL;
        PyErr_SetString(PyExc_RuntimeError, "PyBullet's shared object lacks a function of its C API");
        return NULL;
    }
    Py_INCREF(error);
    Py_XSETREF(b3.error, error);
    b3.clients = (b3Client *)(connect - connect_value + clients_value);
    b3.n_clients = (int)(clients_size / sizeof(b3Client));
    Py_RETURN_NONE;
}

/* The live handle of a client id, as each PyBullet function looks it up; NULL (and an exception) if none. */
static b3Client client_handle(int client)
{
    if (b3.clients == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "PyBullet's C API is not bound");
        return NULL;
    }
    b3Client h = client >= 0 && client < b3.n_clients ? b3.clients[client] : NULL;
    if (h == NULL || !b3.can_submit(h)) {
        PyErr_Format(b3.error, "PyBullet client %d is not connected", client);
        return NULL;
    }
    return h;
}

/* Positions and velocities of the api's joints, one state request (as getJointStates). */
static int read_joints(Api *a, double *q, double *qd)
{
    b3Status status = b3.submit(a->handle, b3.state_init(a->handle, a->body));
    int type = b3.status_type(status);
    if (a->state_done < 0)
        a->state_done = type;  /* attach's first request: checked against getJointStates by the caller */
    if (type != a->state_done) {
        PyErr_SetString(b3.error, "getJointStates through the C API failed");
        return -1;
    }
    for (int j = 0; j < NJ; j++) {
        struct b3JointSensorState s;
        if (!b3.joint_state(a->handle, status, a->joints[j], &s)) {
            PyErr_SetString(b3.error, "getJointStates through the C API failed (2)");
            return -1;
        }
        q[j] = s.m_jointPosition;
        qd[j] = s.m_jointVelocity;
    }
    return 0;
}

static void free_api(PyObject *capsule) { PyMem_Free(PyCapsule_GetPointer(capsule, API_CAPSULE)); }

static PyObject *attach(PyObject *self, PyObject *args)
{
    (void)self;
    Api a = {0};
    PyObject *joints_o, *dofs_o;
    if (!PyArg_ParseTuple(args, "iiOOi", &a.client, &a.body, &joints_o, &dofs_o, &a.torque_mode))
        return NULL;
    double joints[NJ], dofs[NJ];
    if (read_doubles(joints_o, joints, "joints") || read_doubles(dofs_o, dofs, "dofs"))
        return NULL;
    for (int j = 0; j < NJ; j++) {
        a.joints[j] = (int)joints[j];
        a.dofs[j] = (int)dofs[j];
    }
    a.handle = client_handle(a.client);
    if (a.handle == NULL)
        return NULL;
    a.state_done = -1;
    double q[NJ], qd[NJ];
    if (read_joints(&a, q, qd))
        return NULL;
    Api *heap = PyMem_Malloc(sizeof a);
    if (heap == NULL)
        return PyErr_NoMemory();
    *heap = a;
    PyObject *capsule = PyCapsule_New(heap, API_CAPSULE, free_api);
    if (capsule == NULL) {
        PyMem_Free(heap);
        return NULL;
    }
    PyObject *ql = list_of(q), *qdl = list_of(qd);
    if (ql == NULL || qdl == NULL) {
        Py_XDECREF(ql);
        Py_XDECREF(qdl);
        Py_DECREF(capsule);
        return NULL;
    }
    return Py_BuildValue("(NNN)", capsule, ql, qdl);
}

/* The live handle of an api capsule, or NULL (and an exception) if its server is gone or another one. */
static Api *live_api(PyObject *api_o)
{
    Api *api = PyCapsule_GetPointer(api_o, API_CAPSULE);
    if (api == NULL)
        return NULL;
    b3Client live = client_handle(api->client);
    if (live == NULL)
        return NULL;
    if (live != api->handle) {
        PyErr_Format(b3.error, "PyBullet client %d is another connection than the one attached", api->client);
        return NULL;
    }
    return api;
}

/* The frame of a link (getLinkState with computeForwardKinematics, then getMatrixFromQuaternion's matrix with the
 * same double operations: pybullet.c, after btMatrix3x3): position (3) and row-major rotation (9). */
static int link_frame(Api *api, int link, double *pos, double *m)
{
    b3Command command = b3.state_init(api->handle, api->body);
    b3.compute_kinematics(command, 1);
    b3Status status = b3.submit(api->handle, command);
    struct b3LinkState ls;
    if (b3.status_type(status) != api->state_done || !b3.link_state(api->handle, status, link, &ls)) {
        PyErr_SetString(b3.error, "getLinkState through the C API failed");
        return -1;
    }
    const double *quat = ls.m_worldLinkFrameOrientation;
    memcpy(pos, ls.m_worldLinkFramePosition, 3 * sizeof(double));
    double d = quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] + quat[3] * quat[3];
    double s = 2.0 / d;
    double xs = quat[0] * s, ys = quat[1] * s, zs = quat[2] * s;
    double wx = quat[3] * xs, wy = quat[3] * ys, wz = quat[3] * zs;
    double xx = quat[0] * xs, xy = quat[0] * ys, xz = quat[0] * zs;
    double yy = quat[1] * ys, yz = quat[1] * zs, zz = quat[2] * zs;
    double r[9] = {1.0 - (yy + zz), xy - wz, xz + wy, xy + wz, 1.0 - (xx + zz), yz - wx, xz - wy, yz + wx, 1.0 - (xx + yy)};
    memcpy(m, r, sizeof r);
    return 0;
}

/* frame(api, link, position, rotation) -> None: the link frame's world position (3) and rotation matrix (3 x 3,
 * row-major) as getLinkState(body, link, computeForwardKinematics=True) and getMatrixFromQuaternion give them: the
 * same request, and the quaternion's matrix with the same double operations (pybullet.c, after btMatrix3x3). */
static PyObject *frame(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *api_o, *pos_o, *rot_o;
    int link;
    if (!PyArg_ParseTuple(args, "OiOO", &api_o, &link, &pos_o, &rot_o))
        return NULL;
    Api *api = live_api(api_o);
    if (api == NULL)
        return NULL;
    Py_buffer pv, rv;
    if (PyObject_GetBuffer(pos_o, &pv, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0)
        return NULL;
    if (PyObject_GetBuffer(rot_o, &rv, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
        PyBuffer_Release(&pv);
        return NULL;
    }
    PyObject *result = NULL;
    if (pv.len != 3 * (Py_ssize_t)sizeof(double) || rv.len != 9 * (Py_ssize_t)sizeof(double) || pv.format == NULL
        || rv.format == NULL || strcmp(pv.format, "d") != 0 || strcmp(rv.format, "d") != 0) {
        PyErr_SetString(PyExc_ValueError, "frame: position and rotation must be writable float64 arrays of 3 and 3 x 3");
        goto done;
    }
    if (link_frame(api, link, pv.buf, rv.buf))
        goto done;
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&pv);
    PyBuffer_Release(&rv);
    return result;
}

/* One physics step through the C API: the joint torques, the load (force NULL: none) at `point`, the step, and the
 * joint states read into q and qd: setJointMotorControlArray, applyExternalForce, stepSimulation and getJointStates'
 * commands. 0, or -1 with an exception. */
static int physics_step(Api *api, const double *torques, const double *force, int link, const double *point,
                        int flags, double *q, double *qd)
{
    b3Client h = api->handle;
    b3Command command = b3.control_init(h, api->body, api->torque_mode);
    for (int j = 0; j < NJ; j++)
        b3.set_torque(command, api->dofs[j], torques[j]);
    b3.submit(h, command);
    if (force != NULL) {
        command = b3.force_init(h);
        b3.force(command, api->body, link, force, point, flags);
        b3.submit(h, command);
    }
    b3.submit(h, b3.step_init(h));
    return read_joints(api, q, qd);
}

/* physics_calls(api, n, torques, force, position, link, flags) -> None: n physics steps of PyBullet's four calls
 * through the C API alone (the torques held, the load at `position`), as the compiled steps make them: the floor of
 * a control step with this plant (PybulletPlant.time_physics_calls). */
static PyObject *physics_calls(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *api_o, *torques_o, *force_o, *point_o;
    int n, link, flags;
    if (!PyArg_ParseTuple(args, "OiOOOii", &api_o, &n, &torques_o, &force_o, &point_o, &link, &flags))
        return NULL;
    Api *api = live_api(api_o);
    double torques[NJ], force[3], point[3], q[NJ], qd[NJ];
    if (api == NULL || read_doubles(torques_o, torques, "torques") || read_vector3(force_o, force, "force")
        || read_vector3(point_o, point, "position"))
        return NULL;
    for (int i = 0; i < n; i++)
        if (physics_step(api, torques, force, link, point, flags, q, qd))
            return NULL;
    Py_RETURN_NONE;
}

/* Items of the plant tuple (see the header), once servo_of has checked it. */
#define PLANT_MODEL(plant) PyTuple_GET_ITEM(plant, 7)
#define PLANT_DATA(plant) PyTuple_GET_ITEM(plant, 8)
#define PLANT_API(plant) PyTuple_GET_ITEM(plant, 17)

/* What one control period of physics steps needs besides its command and state. */
typedef struct {
    int n, viscous, loaded, force_link, force_flags;
    double dt, lo[NJ], hi[NJ], qdmax[NJ], kp[NJ], ki[NJ], visc[NJ], force[3], point[3];
    PyObject *gravity, *grav_args;  /* computeGeneralizedGravity and (model, data, q): q's buffer is the state's q */
    Api *api;                       /* PyBullet's C API, or NULL: its Python objects below */
    PyObject *set_torques, *set_args, *set_kwargs, *apply_force, *force_args, *step_sim, *step_args, *joint_states,
        *state_args;
} Servo;

/* The physics steps of one control period: q (the buffer grav_args' configuration reads), v, integral and tau are
 * updated in place; *saturated is set as in the Python loop. 0, or -1 with an exception. */
static int servo_period(const Servo *sv, const double *u, double *q, double *v, double *integral, double *tau,
                        int *saturated)
{
    double g[NJ], applied[NJ], qs[NJ];
    const double dt = sv->dt;
    for (int s = 0; s < sv->n; s++) {
        PyObject *gr = PyObject_Call(sv->gravity, sv->grav_args, NULL);
        if (gr == NULL)
            return -1;
        int bad = read_doubles(gr, g, "gravity");
        Py_DECREF(gr);
        if (bad)
            return -1;
        int clipped = 0;
        for (int j = 0; j < NJ; j++) {
            double ei = u[j] - v[j];
            double ii = integral[j] + ei * dt;
            double raw = g[j] + sv->kp[j] * ei + sv->ki[j] * ii;
            /* = min(max(raw, -tau_max), tau_max): a NaN passes through and counts as clipped. */
            double ti = raw > sv->hi[j] ? sv->hi[j] : raw < sv->lo[j] ? sv->lo[j] : raw;
            if (ti != raw)
                clipped = 1;
            integral[j] = ii;
            tau[j] = ti;
        }
        if (clipped) {
            *saturated = 1;
            /* Anti-windup: do not integrate while the output is clipped. */
            for (int j = 0; j < NJ; j++)
                integral[j] = integral[j] - (u[j] - v[j]) * dt;
        }
        for (int j = 0; j < NJ; j++)
            applied[j] = sv->viscous ? tau[j] - sv->visc[j] * v[j] : tau[j];
        if (sv->api != NULL) {
            if (physics_step(sv->api, applied, sv->loaded ? sv->force : NULL, sv->force_link, sv->point,
                             sv->force_flags, qs, v))
                return -1;
        } else {
            PyObject *forces = list_of(applied);
            if (forces == NULL)
                return -1;
            int set = PyDict_SetItemString(sv->set_kwargs, "forces", forces);
            Py_DECREF(forces);
            if (set)
                return -1;
            PyObject *r = PyObject_Call(sv->set_torques, sv->set_args, sv->set_kwargs);
            if (r == NULL)
                return -1;
            Py_DECREF(r);
            if (sv->loaded) {
                r = PyObject_Call(sv->apply_force, sv->force_args, NULL);
                if (r == NULL)
                    return -1;
                Py_DECREF(r);
            }
            r = PyObject_Call(sv->step_sim, sv->step_args, NULL);
            if (r == NULL)
                return -1;
            Py_DECREF(r);
            r = PyObject_Call(sv->joint_states, sv->state_args, NULL);
            if (r == NULL)
                return -1;
            bad = read_states(r, qs, v);
            Py_DECREF(r);
            if (bad)
                return -1;
        }
        memcpy(q, qs, sizeof qs);
        if (!*saturated)
            for (int j = 0; j < NJ; j++)
                if (fabs(v[j]) >= sv->qdmax[j])
                    *saturated = 1;
    }
    if (sv->api == NULL) {
        PyDict_DelItemString(sv->set_kwargs, "forces");
        PyErr_Clear();
    }
    return 0;
}

/* The servo's fixed part out of the plant tuple; the api checked live. 0, or -1 with an exception. */
static int servo_of(PyObject *plant, Servo *sv, double *qdsat)
{
    PyObject *lo_o, *hi_o, *qdmax_o, *qdsat_o, *model, *data, *api_o;  /* model, data: PLANT_MODEL, PLANT_DATA */
    memset(sv, 0, sizeof *sv);
    if (!PyArg_ParseTuple(plant, "idOOOOOOOOO!O!OOO!OO!O;plant: (n, dt, -tau_max, tau_max, qd_max, qd_sat, gravity, "
                          "model, data, set_torques, set_args, set_kwargs, apply_force, step_sim, step_args, "
                          "joint_states, state_args, api)",
                          &sv->n, &sv->dt, &lo_o, &hi_o, &qdmax_o, &qdsat_o, &sv->gravity, &model, &data,
                          &sv->set_torques, &PyTuple_Type, &sv->set_args, &PyDict_Type, &sv->set_kwargs,
                          &sv->apply_force, &sv->step_sim, &PyTuple_Type, &sv->step_args, &sv->joint_states,
                          &PyTuple_Type, &sv->state_args, &api_o))
        return -1;
    if (api_o != Py_None && (sv->api = live_api(api_o)) == NULL)  /* the server is gone, or another one */
        return -1;
    if (read_doubles(lo_o, sv->lo, "-tau_max") || read_doubles(hi_o, sv->hi, "tau_max")
        || read_doubles(qdmax_o, sv->qdmax, "qd_max") || read_doubles(qdsat_o, qdsat, "qd_sat"))
        return -1;
    return 0;
}

/* The load (applyExternalForce's arguments) into sv: None, or (body, link, force, position, flags, client). */
static int load_of(PyObject *force_args, Servo *sv)
{
    sv->loaded = force_args != Py_None;
    sv->force_args = force_args;
    if (!sv->loaded)
        return 0;
    if (!PyTuple_Check(force_args)) {
        PyErr_SetString(PyExc_TypeError, "substeps: force_args must be a tuple or None");
        return -1;
    }
    PyObject *force_o, *point_o;
    int body_unused, client_unused;
    if (!PyArg_ParseTuple(force_args, "iiOOii;force_args: (body, link, force, position, flags, client)",
                          &body_unused, &sv->force_link, &force_o, &point_o, &sv->force_flags, &client_unused))
        return -1;
    return read_vector3(force_o, sv->force, "force") || read_vector3(point_o, sv->point, "position") ? -1 : 0;
}

/* Whether no sum of q and qd can overflow: then their sums are finite (state_is_finite without numpy). */
static int tame_state(const double *q, const double *qd)
{
    for (int j = 0; j < NJ; j++)
        if (!(fabs(q[j]) <= 1e300) || !(fabs(qd[j]) <= 1e300))
            return 0;
    return 1;
}

static int command_saturated(const double *u, const double *qdsat)
{
    for (int j = 0; j < NJ; j++)
        if (fabs(u[j]) >= qdsat[j])  /* the command at a joint-velocity limit (a NaN is not) */
            return 1;
    return 0;
}

static PyObject *substeps(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *plant, *u_o, *kp_o, *ki_o, *visc_o, *force_args, *q0_o, *qd0_o, *int0_o, *out_o;
    if (!PyArg_ParseTuple(args, "O!OOOOOOOOO", &PyTuple_Type, &plant, &u_o, &kp_o, &ki_o, &visc_o, &force_args,
                          &q0_o, &qd0_o, &int0_o, &out_o))
        return NULL;
    Servo sv;
    double qdsat[NJ], u[NJ], v[NJ], integral[NJ], tau[NJ] = {0.0};
    if (servo_of(plant, &sv, qdsat) || load_of(force_args, &sv))
        return NULL;
    sv.viscous = visc_o != Py_None;
    if (read_doubles(u_o, u, "u") || read_doubles(qd0_o, v, "qd") || read_doubles(int0_o, integral, "integral")
        || read_doubles(kp_o, sv.kp, "kp") || read_doubles(ki_o, sv.ki, "ki")
        || (sv.viscous && read_doubles(visc_o, sv.visc, "viscous")))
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
    int saturated = command_saturated(u, qdsat);
    /* q as the float64 array of 6 that gravity reads: the first row of out. */
    PyObject *q_row = PySequence_GetItem(out_o, 0);
    sv.grav_args = q_row == NULL ? NULL : PyTuple_Pack(3, PLANT_MODEL(plant), PLANT_DATA(plant), q_row);
    Py_XDECREF(q_row);
    if (sv.grav_args == NULL) {
        PyBuffer_Release(&ov);
        return NULL;
    }
    int bad = servo_period(&sv, u, q, v, integral, tau, &saturated);
    Py_DECREF(sv.grav_args);
    if (bad) {
        PyBuffer_Release(&ov);
        return NULL;
    }
    memcpy(q + NJ, v, sizeof v);
    memcpy(q + 2 * NJ, tau, sizeof tau);
    memcpy(q + 3 * NJ, integral, sizeof integral);
    int tame = tame_state(q, v);
    PyBuffer_Release(&ov);
    return Py_BuildValue("(NN)", PyBool_FromLong(saturated), PyBool_FromLong(tame));
}


/* A writable C-contiguous float64 (or bool, with kind '?') buffer of n items; 0, or -1 with an exception. */
static int writable(PyObject *obj, Py_buffer *v, Py_ssize_t n, const char *format, const char *what)
{
    if (PyObject_GetBuffer(obj, v, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0)
        return -1;
    if (v->format == NULL || strcmp(v->format, format) != 0 || v->len != n * v->itemsize) {
        PyBuffer_Release(v);
        PyErr_Format(PyExc_ValueError, "repetition: %s must be a writable C-contiguous %s array of %zd values", what,
                     format, n);
        return -1;
    }
    return 0;
}

enum { L_P, L_AXIS, L_Q, L_QD, L_U, L_TAU, L_SAT, L_TIME, L_FAILED, N_LOGS };
enum { S_Q, S_QD, S_INTEGRAL, S_ROT, S_TCP, S_AXIS, S_SPAN, S_SEEN, N_STATE };

/* repetition(plant, servo, controller, logs, k0, n_steps, p_ref, abort_error) -> (done, checked, u_prev)
 *
 * The control steps k0, k0 + 1, ... of winding_env.rollout.run_repetition's loop, without the Python between them:
 * for each, the controller's solve (its Python method, which runs the compiled control step), the plant's physics
 * steps (servo_period through the C API; the load at the TCP), the TCP's frame (frame's request, the TCP as
 * pos + rot @ tcp_offset with numpy's own matmul), the logs, and the loop's checks.
 *
 * plant: PybulletPlant's compiled tuple, with an attached api;
 * servo: (kp, ki, viscous or None, payload, gravity, tension, anchors or None, norm, span, link, flags, q, qd,
 *   integral, rot, tcp_offset, tcp, axis): the load's mass and g; the thread tension with the anchors ((n_steps + 1)
 *   x 3) it pulls toward and numpy's norm for its direction (None: no pull), span (3) the array the norm reads; q,
 *   qd, integral, tcp and axis hold the state before k0 and receive it after the last step (q is the array gravity
 *   reads), rot (3 x 3) the TCP frame's rotation, tcp_offset the array numpy multiplies by it;
 * controller: (solve, u_prev, p_padded, q_star or None, z_star or None, horizon, noise, normal or None, q_seen): with
 *   the generator's normal, the controller sees q_seen = q + normal(0.0, noise, 6) (q itself without it);
 * logs: (p_meas, axis, q, qd, u, tau, saturated, solve_time, failed), the loop's arrays.
 *
 * Stops after the last step, or after a step whose checks it cannot decide bit for bit like the Python loop (a state
 * whose sums might not be finite, a TCP error within 1e-9 of the bound or over it): done is the number of the steps
 * run, checked whether the last one's checks passed here (if not, the caller makes them), u_prev its command. */
static PyObject *repetition(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *plant, *servo_o, *ctrl_o, *logs_o, *p_ref_o;
    Py_ssize_t k0, n_steps;
    double abort_error;
    if (!PyArg_ParseTuple(args, "O!O!O!O!nnOd", &PyTuple_Type, &plant, &PyTuple_Type, &servo_o, &PyTuple_Type,
                          &ctrl_o, &PyTuple_Type, &logs_o, &k0, &n_steps, &p_ref_o, &abort_error))
        return NULL;
    Servo sv;
    double qdsat[NJ];
    if (servo_of(plant, &sv, qdsat))
        return NULL;
    if (sv.api == NULL) {
        PyErr_SetString(PyExc_ValueError, "repetition: the plant has no attached C API");
        return NULL;
    }
    PyObject *kp_o, *ki_o, *visc_o, *anchors_o, *norm, *st[N_STATE], *offset_o;
    double payload, gravity, tension;
    int link, flags;
    if (!PyArg_ParseTuple(servo_o, "OOOdddOOOiiOOOOOOO;servo: (kp, ki, viscous, payload, gravity, tension, anchors, "
                          "norm, span, link, flags, q, qd, integral, rot, tcp_offset, tcp, axis)", &kp_o, &ki_o, &visc_o,
                          &payload, &gravity, &tension, &anchors_o, &norm, &st[S_SPAN], &link, &flags, &st[S_Q],
                          &st[S_QD], &st[S_INTEGRAL], &st[S_ROT], &offset_o, &st[S_TCP], &st[S_AXIS]))
        return NULL;
    int pulled = anchors_o != Py_None;  /* the thread tension pulls the TCP toward the anchor of each step */
    sv.viscous = visc_o != Py_None;
    sv.loaded = payload > 0.0 || (pulled && tension > 0.0);
    sv.force_link = link, sv.force_flags = flags;
    if (read_doubles(kp_o, sv.kp, "kp") || read_doubles(ki_o, sv.ki, "ki")
        || (sv.viscous && read_doubles(visc_o, sv.visc, "viscous")))
        return NULL;
    if (pulled && (!(tension > 0.0) || !PyCallable_Check(norm))) {
        PyErr_SetString(PyExc_ValueError, "repetition: anchors need a positive tension and a callable norm");
        return NULL;
    }
    PyObject *solve, *u_prev, *p_padded, *q_star, *z_star, *normal, *seen_o;
    Py_ssize_t horizon;
    double noise;
    if (!PyArg_ParseTuple(ctrl_o, "OOOOOndOO;controller: (solve, u_prev, p_padded, q_star, z_star, horizon, noise, "
                          "normal, q_seen)", &solve, &u_prev, &p_padded, &q_star, &z_star, &horizon, &noise, &normal,
                          &seen_o))
        return NULL;
    int pose = q_star != Py_None, noisy = normal != Py_None;
    if (noisy && !PyCallable_Check(normal)) {
        PyErr_SetString(PyExc_TypeError, "repetition: normal must be callable (the generator's normal) or None");
        return NULL;
    }
    st[S_SEEN] = noisy ? seen_o : st[S_Q];  /* what the controller sees: q, or q plus the noise of the step */
    PyObject *lg[N_LOGS];
    if (!PyArg_ParseTuple(logs_o, "OOOOOOOOO;logs: (p_meas, axis, q, qd, u, tau, saturated, solve_time, failed)",
                          &lg[L_P], &lg[L_AXIS], &lg[L_Q], &lg[L_QD], &lg[L_U], &lg[L_TAU], &lg[L_SAT], &lg[L_TIME],
                          &lg[L_FAILED]))
        return NULL;
    if (k0 < 0 || k0 > n_steps || horizon < 1) {
        PyErr_SetString(PyExc_ValueError, "repetition: k0, n_steps or horizon out of range");
        return NULL;
    }
    Py_buffer sb[N_STATE], lb[N_LOGS], pr, an;
    int held_s = 0, held_l = 0, held_p = 0, held_a = 0;
    static const Py_ssize_t state_n[N_STATE] = {NJ, NJ, NJ, 9, 3, 3, 3, NJ};
    static const char *state_names[N_STATE] = {"q", "qd", "integral", "rot", "tcp", "axis", "span", "q_seen"};
    const Py_ssize_t rows = n_steps + 1;
    const Py_ssize_t log_n[N_LOGS] = {3 * rows, 3 * rows, NJ * rows, NJ * rows, NJ * n_steps, NJ * n_steps, n_steps,
                                      n_steps, n_steps};
    static const char *log_names[N_LOGS] = {"p_meas", "axis", "q", "qd", "u", "tau", "saturated", "solve_time",
                                            "failed"};
    PyObject *result = NULL, *p_win = NULL, *q_win = NULL, *z_win = NULL, *res = NULL, *u_o = NULL, *y = NULL;
    Py_INCREF(u_prev);
    for (; held_s < N_STATE; held_s++)
        if (writable(st[held_s], &sb[held_s], state_n[held_s], "d", state_names[held_s]))
            goto done;
    for (; held_l < N_LOGS; held_l++)
        if (writable(lg[held_l], &lb[held_l], log_n[held_l], held_l == L_SAT || held_l == L_FAILED ? "?" : "d",
                     log_names[held_l]))
            goto done;
    if (PyObject_GetBuffer(p_ref_o, &pr, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0)
        goto done;
    held_p = 1;
    if (pr.format == NULL || strcmp(pr.format, "d") != 0 || pr.len != 3 * rows * (Py_ssize_t)sizeof(double)) {
        PyErr_SetString(PyExc_ValueError, "repetition: p_ref must be a C-contiguous float64 array of (n_steps + 1) x 3");
        goto done;
    }
    if (pulled) {
        if (PyObject_GetBuffer(anchors_o, &an, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0)
            goto done;
        held_a = 1;
        if (an.format == NULL || strcmp(an.format, "d") != 0 || an.len != 3 * rows * (Py_ssize_t)sizeof(double)) {
            PyErr_SetString(PyExc_ValueError, "repetition: anchors must be a C-contiguous float64 array of "
                            "(n_steps + 1) x 3");
            goto done;
        }
    }
    double *q = sb[S_Q].buf, *v = sb[S_QD].buf, *integral = sb[S_INTEGRAL].buf, *rot = sb[S_ROT].buf;
    double *tcp = sb[S_TCP].buf, *axis = sb[S_AXIS].buf, *p_ref = pr.buf, *span = sb[S_SPAN].buf;
    double *seen = sb[S_SEEN].buf;
    sv.grav_args = PyTuple_Pack(3, PLANT_MODEL(plant), PLANT_DATA(plant), st[S_Q]);
    if (sv.grav_args == NULL)
        goto done;
    Py_ssize_t k = k0;
    int checked = 1;
    for (; k < n_steps; k++) {
        if (noisy) {  /* q_seen = q + rng.normal(0.0, noise, nq), numpy's draw and elementwise sum */
            PyObject *draw = PyObject_CallFunction(normal, "ddn", 0.0, noise, (Py_ssize_t)NJ);
            double d[NJ];
            int bad = draw == NULL || read_doubles(draw, d, "normal");
            Py_XDECREF(draw);
            if (bad)
                goto done;
            for (int j = 0; j < NJ; j++)
                seen[j] = q[j] + d[j];
        }
        p_win = PySequence_GetSlice(p_padded, k + 1, k + 1 + horizon);
        if (p_win == NULL)
            goto done;
        if (pose) {
            q_win = PySequence_GetSlice(q_star, k + 1, k + 1 + horizon);
            z_win = q_win == NULL ? NULL : PySequence_GetSlice(z_star, k + 1, k + 1 + horizon);
            if (z_win == NULL)
                goto done;
            res = PyObject_CallFunctionObjArgs(solve, st[S_SEEN], st[S_QD], u_prev, p_win, q_win, z_win, NULL);
            Py_CLEAR(q_win);
            Py_CLEAR(z_win);
        } else {
            res = PyObject_CallFunctionObjArgs(solve, st[S_SEEN], st[S_QD], u_prev, p_win, NULL);
        }
        Py_CLEAR(p_win);
        if (res == NULL || live_api(PLANT_API(plant)) == NULL)  /* solve may have run anything */
            goto done;
        u_o = PyObject_GetAttrString(res, "u");
        PyObject *time_o = PyObject_GetAttrString(res, "solve_time_s");
        PyObject *failed_o = PyObject_GetAttrString(res, "failed");
        Py_CLEAR(res);
        double u[NJ], tau[NJ] = {0.0};
        double solve_time = time_o == NULL ? -1.0 : PyFloat_AsDouble(time_o);
        int failed = failed_o == NULL ? -1 : PyObject_IsTrue(failed_o);
        Py_XDECREF(time_o);
        Py_XDECREF(failed_o);
        if (u_o == NULL || PyErr_Occurred() || failed < 0 || read_doubles(u_o, u, "u"))
            goto done;
        /* The plant's step: the load at the TCP of the state before it, the payload's weight and the thread's pull
         * toward the step's anchor (PybulletPlant.step: its direction from numpy's norm, the rest elementwise). */
        memcpy(sv.point, tcp, sizeof sv.point);
        sv.force[0] = 0.0, sv.force[1] = 0.0, sv.force[2] = -payload * gravity;
        if (pulled) {
            const double *anchor = (const double *)an.buf + 3 * k;
            for (int i = 0; i < 3; i++)
                span[i] = anchor[i] - tcp[i];
            PyObject *len_o = PyObject_CallOneArg(norm, st[S_SPAN]);
            double length = len_o == NULL ? -1.0 : PyFloat_AsDouble(len_o);
            Py_XDECREF(len_o);
            if (len_o == NULL || PyErr_Occurred())
                goto done;
            if (length > 1e-9) {
                double f = tension / length;
                sv.force[0] = f * span[0], sv.force[1] = f * span[1], sv.force[2] = f * span[2] - payload * gravity;
            }
        }
        int saturated = command_saturated(u, qdsat);
        if (servo_period(&sv, u, q, v, integral, tau, &saturated))
            goto done;
        memcpy((double *)lb[L_U].buf + NJ * k, u, sizeof u);
        memcpy((double *)lb[L_TAU].buf + NJ * k, tau, sizeof tau);
        ((char *)lb[L_SAT].buf)[k] = (char)saturated;
        ((double *)lb[L_TIME].buf)[k] = solve_time;
        ((char *)lb[L_FAILED].buf)[k] = (char)failed;
        /* The TCP frame after it: tcp = pos + rot @ tcp_offset, the matmul numpy's own (as the plant computes it). */
        double pos[3];
        if (link_frame(sv.api, link, pos, rot))
            goto done;
        y = PyNumber_MatrixMultiply(st[S_ROT], offset_o);
        double yv[3];
        if (y == NULL || read_vector3(y, yv, "tcp_offset's image"))
            goto done;
        Py_CLEAR(y);
        for (int i = 0; i < 3; i++) {
            tcp[i] = pos[i] + yv[i];
            axis[i] = rot[3 * i + 2];
        }
        memcpy((double *)lb[L_P].buf + 3 * (k + 1), tcp, 3 * sizeof(double));
        memcpy((double *)lb[L_AXIS].buf + 3 * (k + 1), axis, 3 * sizeof(double));
        memcpy((double *)lb[L_Q].buf + NJ * (k + 1), q, NJ * sizeof(double));
        memcpy((double *)lb[L_QD].buf + NJ * (k + 1), v, NJ * sizeof(double));
        Py_SETREF(u_prev, u_o);
        u_o = NULL;
        /* The loop's checks, where their outcome is certain: a finite state, a TCP error clearly inside the bound. */
        const double *ref = p_ref + 3 * (k + 1);
        double m0 = tcp[0] - ref[0], m1 = tcp[1] - ref[1], m2 = tcp[2] - ref[2];
        double error = sqrt(m0 * m0 + m1 * m1 + m2 * m2);
        if (!tame_state(q, v) || !(error < abort_error * (1.0 - 1e-9))) {
            checked = 0;
            k++;
            break;
        }
    }
    result = Py_BuildValue("(nNO)", k, PyBool_FromLong(checked), u_prev);
done:
    Py_XDECREF(sv.grav_args);
    Py_XDECREF(p_win);
    Py_XDECREF(q_win);
    Py_XDECREF(z_win);
    Py_XDECREF(res);
    Py_XDECREF(u_o);
    Py_XDECREF(y);
    Py_DECREF(u_prev);
    for (int i = 0; i < held_s; i++)
        PyBuffer_Release(&sb[i]);
    for (int i = 0; i < held_l; i++)
        PyBuffer_Release(&lb[i]);
    if (held_p)
        PyBuffer_Release(&pr);
    if (held_a)
        PyBuffer_Release(&an);
    return result;
}

static PyMethodDef methods[] = {
    {"bind", bind, METH_VARARGS, "Resolve PyBullet's C API in its loaded shared object (see the source's header)."},
    {"attach", attach, METH_VARARGS, "The C API's handle of a plant's client, body and joints (see the source's header)."},
    {"frame", frame, METH_VARARGS, "A link frame's world position and rotation (see the source's header)."},
    {"physics_calls", physics_calls, METH_VARARGS, "PyBullet's four calls alone, n times (see the source's header)."},
    {"substeps", substeps, METH_VARARGS, "The physics steps of one control period (see the source's header)."},
    {"repetition", repetition, METH_VARARGS, "Control steps of a repetition (see its definition)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "servo_step", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit_servo_step(void) { return PyModule_Create(&module); }
