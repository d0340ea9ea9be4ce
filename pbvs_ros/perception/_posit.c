/* POSIT compiled: the steps of pbvs_ros/perception/posit.py's Posit._setup, _iterate and _finish,
 * one for one. The arithmetic differs only where numpy's or Python's does in its own way (the
 * product [u; v] W, which numpy hands to BLAS, and math.hypot of three numbers), so the two give
 * the same pose to round-off; a stop or refusal test that lands within round-off of its threshold
 * can go either way (test/test_posit_compiled.py holds them together).
 *
 * posit(W, uv, model, out, fx, fy, cx, cy, limit, max_iterations) -> (status, iterations, converged, rms)
 *   W      (N, 13) float64, C order: pos_terms_matrix with no zero entry (Posit.W)
 *   uv     (N, 2)  float64, C order: the image points [px]
 *   model  (N, 3)  float64, C order: the model points [m]
 *   out    (4, 4)  float64, C order, writable: c_M_o on success
 *   limit  (tolerance / radius)^2, the stop on |delta q|^2
 * status 0 is a pose; 1-4 are posit.py's PoseError messages (COMPILED_ERRORS there). Image
 * points beyond MAX_PIXEL (posit.py's too) are refused with the non-finite ones: below it nothing
 * overflows, and both steps refuse the same images.
 * Only plain doubles and the buffer protocol: no numpy C API, so it builds against any numpy.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

enum { POSE = 0, NOT_FINITE = 1, NO_SCALED_ROTATION = 2, PARALLEL = 3, BEHIND = 4 };

static const double SQRT_HALF = 0.70710678118654757; /* math.sqrt(0.5) */
static const double MAX_PIXEL = 1e9;                  /* posit.py's MAX_PIXEL [px] */
static const double MIN_FOCAL = 1e-6, MAX_FOCAL = 1e12; /* posit.py's FOCAL_RANGE [px] */

static double norm3(double a, double b, double c)
{
    return hypot(hypot(a, b), c);
}

/* Posit._setup: G_u, G_v = [u; v] W, then cx (cy) off C's diagonal. */
static int setup(const double *W, const double *uv, Py_ssize_t n, double cx, double cy, double gu[13], double gv[13])
{
    for (Py_ssize_t i = 0; i < 2 * n; i++)
        if (!(fabs(uv[i]) <= MAX_PIXEL)) /* NaN too */
            return NOT_FINITE;
    double total = 0.0;
    for (int c = 0; c < 13; c++) {
        double su = 0.0, sv = 0.0;
        for (Py_ssize_t i = 0; i < n; i++) {
            su += uv[2 * i] * W[13 * i + c];
            sv += uv[2 * i + 1] * W[13 * i + c];
        }
        gu[c] = su;
        gv[c] = sv;
        total += su + sv;
    }
    if (!isfinite(total)) /* a model so small that W overflows */
        return NOT_FINITE;
    gu[0] -= cx; gu[4] -= cx; gu[8] -= cx;
    gv[0] -= cy; gv[4] -= cy; gv[8] -= cy;
    return POSE;
}

/* Posit._iterate: POS, then q = k / Z0, until |delta q|^2 < limit. */
static int iterate(const double c[13], const double d[13], double sx, double sy, double limit, long max_iterations,
                   double I[3], double J[3], double *mI, double *mJ, double *Z0, long *iterations, int *converged)
{
    double q0 = 0.0, q1 = 0.0, q2 = 0.0;
    double I0 = c[9], I1 = c[10], I2 = c[11], J0 = d[9], J1 = d[10], J2 = d[11];
    double nI = 0.0, nJ = 0.0;
    for (long iteration = 1; iteration <= max_iterations; iteration++) {
        if (iteration > 1) {
            I0 = c[9] + c[0] * q0 + c[1] * q1 + c[2] * q2;
            I1 = c[10] + c[3] * q0 + c[4] * q1 + c[5] * q2;
            I2 = c[11] + c[6] * q0 + c[7] * q1 + c[8] * q2;
            J0 = d[9] + d[0] * q0 + d[1] * q1 + d[2] * q2;
            J1 = d[10] + d[3] * q0 + d[4] * q1 + d[5] * q2;
            J2 = d[11] + d[6] * q0 + d[7] * q1 + d[8] * q2;
        }
        *mI = norm3(I0, I1, I2);
        *mJ = norm3(J0, J1, J2);
        nI = *mI * sx;
        nJ = *mJ * sy;
        if (nI < 1e-12 || nJ < 1e-12)
            return NO_SCALED_ROTATION;
        double k0 = I1 * J2 - I2 * J1;
        double k1 = I2 * J0 - I0 * J2;
        double k2 = I0 * J1 - I1 * J0;
        double nk = norm3(k0, k1, k2);
        if (nk < 1e-9 * *mI * *mJ)
            return PARALLEL;
        double scale = 0.5 * (nI + nJ) / nk;
        double p0 = k0 * scale, p1 = k1 * scale, p2 = k2 * scale;
        double e0 = p0 - q0, e1 = p1 - q1, e2 = p2 - q2;
        q0 = p0; q1 = p1; q2 = p2;
        if (e0 * e0 + e1 * e1 + e2 * e2 < limit) {
            *iterations = iteration;
            *converged = 1;
            break;
        }
        *iterations = iteration;
        *converged = 0;
    }
    I[0] = I0; I[1] = I1; I[2] = I2;
    J[0] = J0; J[1] = J1; J[2] = J2;
    *Z0 = 2.0 / (nI + nJ);
    return POSE;
}

/* _orthonormal_rows: rows i, j, k of c_R_o from the directions of I and J. */
static void orthonormal_rows(const double I[3], const double J[3], double nI, double nJ, double R[3][3])
{
    double i0 = I[0] / nI, i1 = I[1] / nI, i2 = I[2] / nI;
    double j0 = J[0] / nJ, j1 = J[1] / nJ, j2 = J[2] / nJ;
    double m0 = i0 + j0, m1 = i1 + j1, m2 = i2 + j2;
    double n0 = i0 - j0, n1 = i1 - j1, n2 = i2 - j2;
    double sm = SQRT_HALF / sqrt(m0 * m0 + m1 * m1 + m2 * m2);
    double sn = SQRT_HALF / sqrt(n0 * n0 + n1 * n1 + n2 * n2);
    m0 *= sm; m1 *= sm; m2 *= sm;
    n0 *= sn; n1 *= sn; n2 *= sn;
    i0 = m0 + n0; i1 = m1 + n1; i2 = m2 + n2;
    j0 = m0 - n0; j1 = m1 - n1; j2 = m2 - n2;
    R[0][0] = i0; R[0][1] = i1; R[0][2] = i2;
    R[1][0] = j0; R[1][1] = j1; R[1][2] = j2;
    R[2][0] = i1 * j2 - i2 * j1; R[2][1] = i2 * j0 - i0 * j2; R[2][2] = i0 * j1 - i1 * j0;
}

/* Posit._finish: c_M_o from the last POS, and the reprojection RMS over every point. */
static int finish(const double I[3], const double J[3], double mI, double mJ, double Z0, const double gu[13],
                  const double gv[13], double sx, double sy, double fx, double fy, double cx, double cy,
                  const double *model, const double *uv, Py_ssize_t n, double *out, double *rms)
{
    double R[3][3];
    orthonormal_rows(I, J, mI, mJ, R);
    double X0 = model[0], Y0 = model[1], W0 = model[2];
    double x0 = (gu[12] - cx) * sx;
    double y0 = (gv[12] - cy) * sy;
    double t0 = x0 * Z0 - (R[0][0] * X0 + R[0][1] * Y0 + R[0][2] * W0);
    double t1 = y0 * Z0 - (R[1][0] * X0 + R[1][1] * Y0 + R[1][2] * W0);
    double t2 = Z0 - (R[2][0] * X0 + R[2][1] * Y0 + R[2][2] * W0);
    /* _pixel_rows: K [R | t] */
    double p00 = fx * R[0][0] + cx * R[2][0], p01 = fx * R[0][1] + cx * R[2][1];
    double p02 = fx * R[0][2] + cx * R[2][2], p03 = fx * t0 + cx * t2;
    double p10 = fy * R[1][0] + cy * R[2][0], p11 = fy * R[1][1] + cy * R[2][1];
    double p12 = fy * R[1][2] + cy * R[2][2], p13 = fy * t1 + cy * t2;
    double total = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        double X = model[3 * i], Y = model[3 * i + 1], Z = model[3 * i + 2];
        double z = R[2][0] * X + R[2][1] * Y + R[2][2] * Z + t2;
        if (!(z > 0.0))
            return BEHIND;
        double du = (p00 * X + p01 * Y + p02 * Z + p03) / z - uv[2 * i];
        double dv = (p10 * X + p11 * Y + p12 * Z + p13) / z - uv[2 * i + 1];
        total += du * du + dv * dv;
    }
    *rms = sqrt(total / (double)n);
    double M[16] = {R[0][0], R[0][1], R[0][2], t0, R[1][0], R[1][1], R[1][2], t1,
                    R[2][0], R[2][1], R[2][2], t2, 0.0, 0.0, 0.0, 1.0};
    for (int k = 0; k < 16; k++)
        out[k] = M[k];
    return POSE;
}

static int get_doubles(PyObject *obj, Py_buffer *view, Py_ssize_t count, int writable, const char *name)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0)
        return -1;
    if (view->itemsize != 8 || view->format == NULL || strcmp(view->format, "d") != 0 || view->len != count * 8) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd aligned native float64 values in C order", name, count);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static PyObject *posit(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "posit takes 10 arguments");
        return NULL;
    }
    double numbers[5];
    for (int k = 0; k < 5; k++) {
        numbers[k] = PyFloat_AsDouble(args[4 + k]);
        if (numbers[k] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    double fx = numbers[0], fy = numbers[1], cx = numbers[2], cy = numbers[3], limit = numbers[4];
    long max_iterations = PyLong_AsLong(args[9]);
    if (max_iterations == -1 && PyErr_Occurred())
        return NULL;
    if (max_iterations < 1 || !(fx >= MIN_FOCAL && fx <= MAX_FOCAL) || !(fy >= MIN_FOCAL && fy <= MAX_FOCAL)) {
        PyErr_SetString(PyExc_ValueError, "max_iterations must be >= 1 and fx, fy in [1e-6, 1e12]");
        return NULL;
    }
    Py_buffer uv_view, w_view, model_view, out_view;
    if (PyObject_GetBuffer(args[1], &uv_view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        return NULL;
    Py_ssize_t n = uv_view.len / 16;
    if (uv_view.itemsize != 8 || uv_view.format == NULL || strcmp(uv_view.format, "d") != 0 ||
        uv_view.len != n * 16 || n < 4) {
        PyErr_SetString(PyExc_ValueError, "uv: expected (N, 2) aligned native float64 values in C order, N >= 4");
        PyBuffer_Release(&uv_view);
        return NULL;
    }
    if (get_doubles(args[0], &w_view, 13 * n, 0, "W") < 0) {
        PyBuffer_Release(&uv_view);
        return NULL;
    }
    if (get_doubles(args[2], &model_view, 3 * n, 0, "model") < 0) {
        PyBuffer_Release(&w_view);
        PyBuffer_Release(&uv_view);
        return NULL;
    }
    if (get_doubles(args[3], &out_view, 16, 1, "out") < 0) {
        PyBuffer_Release(&model_view);
        PyBuffer_Release(&w_view);
        PyBuffer_Release(&uv_view);
        return NULL;
    }
    const double *uv = uv_view.buf, *W = w_view.buf, *model = model_view.buf;
    double gu[13], gv[13], I[3], J[3], mI = 0.0, mJ = 0.0, Z0 = 0.0, rms = 0.0;
    long iterations = 0;
    int converged = 0;
    double sx = 1.0 / fx, sy = 1.0 / fy;
    int status = setup(W, uv, n, cx, cy, gu, gv);
    if (status == POSE)
        status = iterate(gu, gv, sx, sy, limit, max_iterations, I, J, &mI, &mJ, &Z0, &iterations, &converged);
    if (status == POSE)
        status = finish(I, J, mI, mJ, Z0, gu, gv, sx, sy, fx, fy, cx, cy, model, uv, n, out_view.buf, &rms);
    PyBuffer_Release(&out_view);
    PyBuffer_Release(&model_view);
    PyBuffer_Release(&w_view);
    PyBuffer_Release(&uv_view);
    return Py_BuildValue("(ilOd)", status, iterations, converged ? Py_True : Py_False, rms);
}

static PyMethodDef methods[] = {
    {"posit", (PyCFunction)(void (*)(void))posit, METH_FASTCALL,
     "posit(W, uv, model, out, fx, fy, cx, cy, limit, max_iterations) -> (status, iterations, converged, rms)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_posit", "POSIT compiled (see posit.py).", -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__posit(void)
{
    return PyModule_Create(&module);
}
