/* Rigid-body dynamics of the UR10e: ABA, RNEA, CRBA (Featherstone, "Rigid Body Dynamics
 * Algorithms", 2008, tables 5.1, 6.2, 7.1), 6x6 Cholesky, forward kinematics.
 * All numbers come from the generated header ur10e_model.h. */
#include <math.h>
#include <string.h>

#include "ur10e_dynamics.h"
#include "ur10e_model.h"

#if UR_MODEL_NJ != UR_NJ
#error "ur10e_model.h was generated for another number of joints"
#endif

/* ---- small linear algebra ------------------------------------------------------- */

static void skew(const double c[3], double S[9]) {
    S[0] = 0.0;   S[1] = -c[2]; S[2] = c[1];
    S[3] = c[2];  S[4] = 0.0;   S[5] = -c[0];
    S[6] = -c[1]; S[7] = c[0];  S[8] = 0.0;
}

static void cross3(const double a[3], const double b[3], double out[3]) {
    double x = a[1] * b[2] - a[2] * b[1];
    double y = a[2] * b[0] - a[0] * b[2];
    double z = a[0] * b[1] - a[1] * b[0];
    out[0] = x; out[1] = y; out[2] = z;
}

/* Spatial inertia (angular; linear) at the frame origin of a body of mass m, centre of
 * mass c and rotational inertia Ic about c. */
static void spatial_inertia(double m, const double c[3], const double Ic[9], double I[36]) {
    double C[9];
    double cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
    skew(c, C);
    for (int r = 0; r < 3; ++r) {
        for (int k = 0; k < 3; ++k) {
            double eye = (r == k) ? 1.0 : 0.0;
            I[r * 6 + k] = Ic[r * 3 + k] + m * (cc * eye - c[r] * c[k]);
            I[r * 6 + k + 3] = m * C[r * 3 + k];
            I[(r + 3) * 6 + k] = -m * C[r * 3 + k];
            I[(r + 3) * 6 + k + 3] = m * eye;
        }
    }
}

/* Rotation of joint i at angle q: R = R_placement * Rz(q). */
static void joint_rotation(const UrModel *m, int i, double q, double R[9]) {
    const double *P = m->place_R[i];
    double c = cos(q), s = sin(q);
    for (int r = 0; r < 3; ++r) {
        R[r * 3 + 0] = c * P[r * 3 + 0] + s * P[r * 3 + 1];
        R[r * 3 + 1] = -s * P[r * 3 + 0] + c * P[r * 3 + 1];
        R[r * 3 + 2] = P[r * 3 + 2];
    }
}

/* A joint transform: the child frame has orientation R and origin p in the parent. */
typedef struct {
    double R[9];
    double p[3];
} Xf;

static void joint_xform(const UrModel *m, int i, double q, Xf *X) {
    joint_rotation(m, i, q, X->R);
    memcpy(X->p, m->place_p[i], sizeof(X->p));
}

/* Motion vector parent -> child: w_c = R^T w_p, v_c = R^T (v_p - p x w_p). */
static void x_motion(const Xf *X, const double mp[6], double mc[6]) {
    const double *R = X->R;
    double pw[3], d[3];
    cross3(X->p, mp, pw);
    d[0] = mp[3] - pw[0];
    d[1] = mp[4] - pw[1];
    d[2] = mp[5] - pw[2];
    for (int r = 0; r < 3; ++r) {
        double w = R[0 * 3 + r] * mp[0] + R[1 * 3 + r] * mp[1] + R[2 * 3 + r] * mp[2];
        double v = R[0 * 3 + r] * d[0] + R[1 * 3 + r] * d[1] + R[2 * 3 + r] * d[2];
        mc[r] = w;
        mc[r + 3] = v;
    }
}

/* Force vector child -> parent: f_p = R f_c, n_p = R n_c + p x f_p. */
static void x_force(const Xf *X, const double fc[6], double fp[6]) {
    const double *R = X->R;
    double n[3], f[3], pf[3];
    for (int r = 0; r < 3; ++r) {
        n[r] = R[r * 3 + 0] * fc[0] + R[r * 3 + 1] * fc[1] + R[r * 3 + 2] * fc[2];
        f[r] = R[r * 3 + 0] * fc[3] + R[r * 3 + 1] * fc[4] + R[r * 3 + 2] * fc[5];
    }
    cross3(X->p, f, pf);
    fp[0] = n[0] + pf[0];
    fp[1] = n[1] + pf[1];
    fp[2] = n[2] + pf[2];
    fp[3] = f[0];
    fp[4] = f[1];
    fp[5] = f[2];
}

static void mat3_mul(const double A[9], const double B[9], double C[9]) {
    for (int r = 0; r < 3; ++r)
        for (int k = 0; k < 3; ++k)
            C[r * 3 + k] = A[r * 3 + 0] * B[0 * 3 + k] + A[r * 3 + 1] * B[1 * 3 + k] +
                           A[r * 3 + 2] * B[2 * 3 + k];
}

/* R A R^T */
static void mat3_rotate(const double R[9], const double A[9], double out[9]) {
    double T[9];
    mat3_mul(R, A, T);
    for (int r = 0; r < 3; ++r)
        for (int k = 0; k < 3; ++k)
            out[r * 3 + k] = T[r * 3 + 0] * R[k * 3 + 0] + T[r * 3 + 1] * R[k * 3 + 1] +
                             T[r * 3 + 2] * R[k * 3 + 2];
}

/* acc += X^T I X for a symmetric spatial inertia I [[A, B], [B^T, C]] in the child
 * frame: rotate (R A R^T, ...), then shift by P = [p]x:
 * A' = A + P B^T - B P - P C P, B' = B + P C, C' = C. */
static void x_inertia_add(const Xf *X, const double I[36], double acc[36]) {
    double A[9], B[9], C[9], A1[9], B1[9], C1[9], P[9], PB[9], BP[9], PC[9], PCP[9];
    for (int r = 0; r < 3; ++r) {
        for (int k = 0; k < 3; ++k) {
            A[r * 3 + k] = I[r * 6 + k];
            B[r * 3 + k] = I[r * 6 + k + 3];
            C[r * 3 + k] = I[(r + 3) * 6 + k + 3];
        }
    }
    mat3_rotate(X->R, A, A1);
    mat3_rotate(X->R, B, B1);
    mat3_rotate(X->R, C, C1);
    skew(X->p, P);
    mat3_mul(B1, P, BP);
    mat3_mul(P, C1, PC);
    mat3_mul(PC, P, PCP);
    for (int r = 0; r < 3; ++r)
        for (int k = 0; k < 3; ++k) PB[r * 3 + k] = -BP[k * 3 + r]; /* P B^T = -(B P)^T */
    for (int r = 0; r < 3; ++r) {
        for (int k = 0; k < 3; ++k) {
            double a = A1[r * 3 + k] + PB[r * 3 + k] - BP[r * 3 + k] - PCP[r * 3 + k];
            double b = B1[r * 3 + k] + PC[r * 3 + k];
            acc[r * 6 + k] += a;
            acc[r * 6 + k + 3] += b;
            acc[(k + 3) * 6 + r] += b;
            acc[(r + 3) * 6 + k + 3] += C1[r * 3 + k];
        }
    }
}

static void mat6_vec(const double A[36], const double x[6], double y[6]) {
    for (int r = 0; r < 6; ++r) {
        double s = 0.0;
        for (int k = 0; k < 6; ++k) s += A[r * 6 + k] * x[k];
        y[r] = s;
    }
}

/* Motion cross product v x m. */
static void crm(const double v[6], const double m[6], double out[6]) {
    double a[3], b[3], c[3];
    cross3(v, m, a);
    cross3(v, m + 3, b);
    cross3(v + 3, m, c);
    out[0] = a[0]; out[1] = a[1]; out[2] = a[2];
    out[3] = b[0] + c[0]; out[4] = b[1] + c[1]; out[5] = b[2] + c[2];
}

/* Force cross product v x* f. */
static void crf(const double v[6], const double f[6], double out[6]) {
    double a[3], b[3], c[3];
    cross3(v, f, a);
    cross3(v + 3, f + 3, b);
    cross3(v, f + 3, c);
    out[0] = a[0] + b[0]; out[1] = a[1] + b[1]; out[2] = a[2] + b[2];
    out[3] = c[0]; out[4] = c[1]; out[5] = c[2];
}

/* ---- model ---------------------------------------------------------------------- */

void ur_model_init(UrModel *m) {
    memset(m, 0, sizeof(*m));
    for (int i = 0; i < UR_NJ; ++i) {
        memcpy(m->place_R[i], UR_MODEL_PLACEMENT_R[i], sizeof(m->place_R[i]));
        memcpy(m->place_p[i], UR_MODEL_PLACEMENT_P[i], sizeof(m->place_p[i]));
        spatial_inertia(UR_MODEL_MASS[i], UR_MODEL_COM[i], UR_MODEL_INERTIA[i], m->inertia[i]);
        m->armature[i] = UR_MODEL_ARMATURE[i];
    }
    memcpy(m->tool_R, UR_MODEL_TOOL_R, sizeof(m->tool_R));
    memcpy(m->tool_p, UR_MODEL_TOOL_P, sizeof(m->tool_p));
    memcpy(m->gravity, UR_MODEL_GRAVITY, sizeof(m->gravity));
    memcpy(m->q_min, UR_MODEL_Q_MIN, sizeof(m->q_min));
    memcpy(m->q_max, UR_MODEL_Q_MAX, sizeof(m->q_max));
    memcpy(m->v_max, UR_MODEL_V_MAX, sizeof(m->v_max));
    memcpy(m->tau_max, UR_MODEL_TAU_MAX, sizeof(m->tau_max));
}

void ur_model_add_point_mass(UrModel *m, double mass, const double com_tool[3]) {
    double c[3], I[36];
    static const double zero[9] = {0};
    for (int r = 0; r < 3; ++r) {
        c[r] = m->tool_p[r];
        for (int k = 0; k < 3; ++k) c[r] += m->tool_R[r * 3 + k] * com_tool[k];
    }
    spatial_inertia(mass, c, zero, I);
    for (int k = 0; k < 36; ++k) m->inertia[UR_NJ - 1][k] += I[k];
}

/* ---- algorithms ----------------------------------------------------------------- */

void ur_aba(const UrModel *m, const double q[UR_NJ], const double v[UR_NJ],
            const double tau[UR_NJ], int gravity, double qdd[UR_NJ]) {
    Xf X[UR_NJ];
    double vel[UR_NJ][6], c[UR_NJ][6], IA[UR_NJ][36], pA[UR_NJ][6];
    double U[UR_NJ][6], D[UR_NJ], u[UR_NJ];
    for (int i = 0; i < UR_NJ; ++i) {
        double vJ[6] = {0.0, 0.0, v[i], 0.0, 0.0, 0.0}, Iv[6];
        joint_xform(m, i, q[i], &X[i]);
        if (i == 0) {
            memcpy(vel[i], vJ, sizeof(vJ));
            memset(c[i], 0, sizeof(c[i]));
        } else {
            x_motion(&X[i], vel[i - 1], vel[i]);
            vel[i][2] += v[i];
            crm(vel[i], vJ, c[i]);
        }
        memcpy(IA[i], m->inertia[i], sizeof(IA[i]));
        mat6_vec(m->inertia[i], vel[i], Iv);
        crf(vel[i], Iv, pA[i]);
    }
    for (int i = UR_NJ - 1; i >= 0; --i) {
        for (int r = 0; r < 6; ++r) U[i][r] = IA[i][r * 6 + 2];
        D[i] = U[i][2] + m->armature[i];
        u[i] = tau[i] - pA[i][2];
        if (i > 0) {
            double Ia[36], pa[6], tmp[6];
            for (int r = 0; r < 6; ++r)
                for (int k = 0; k < 6; ++k) Ia[r * 6 + k] = IA[i][r * 6 + k] - U[i][r] * U[i][k] / D[i];
            mat6_vec(Ia, c[i], tmp);
            for (int r = 0; r < 6; ++r) pa[r] = pA[i][r] + tmp[r] + U[i][r] * u[i] / D[i];
            x_inertia_add(&X[i], Ia, IA[i - 1]);
            x_force(&X[i], pa, tmp);
            for (int r = 0; r < 6; ++r) pA[i - 1][r] += tmp[r];
        }
    }
    double a_prev[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    if (gravity) {
        a_prev[3] = -m->gravity[0];
        a_prev[4] = -m->gravity[1];
        a_prev[5] = -m->gravity[2];
    }
    for (int i = 0; i < UR_NJ; ++i) {
        double a[6], ua = 0.0;
        x_motion(&X[i], a_prev, a);
        for (int r = 0; r < 6; ++r) a[r] += c[i][r];
        for (int r = 0; r < 6; ++r) ua += U[i][r] * a[r];
        qdd[i] = (u[i] - ua) / D[i];
        a[2] += qdd[i];
        memcpy(a_prev, a, sizeof(a));
    }
}

void ur_rnea(const UrModel *m, const double q[UR_NJ], const double *v, const double *qdd,
             int gravity, double tau[UR_NJ]) {
    Xf X[UR_NJ];
    double f[UR_NJ][6];
    double vel_prev[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    double a_prev[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    if (gravity) {
        a_prev[3] = -m->gravity[0];
        a_prev[4] = -m->gravity[1];
        a_prev[5] = -m->gravity[2];
    }
    for (int i = 0; i < UR_NJ; ++i) {
        double vel[6], a[6], Ia[6], Iv[6], fv[6];
        double vi = v ? v[i] : 0.0, ai = qdd ? qdd[i] : 0.0;
        joint_xform(m, i, q[i], &X[i]);
        x_motion(&X[i], vel_prev, vel);
        vel[2] += vi;
        x_motion(&X[i], a_prev, a);
        a[2] += ai;
        if (vi != 0.0) {
            /* vel x (S vi) */
            double vJ[6] = {0.0, 0.0, vi, 0.0, 0.0, 0.0}, cj[6];
            crm(vel, vJ, cj);
            for (int r = 0; r < 6; ++r) a[r] += cj[r];
        }
        mat6_vec(m->inertia[i], a, Ia);
        mat6_vec(m->inertia[i], vel, Iv);
        crf(vel, Iv, fv);
        for (int r = 0; r < 6; ++r) f[i][r] = Ia[r] + fv[r];
        memcpy(vel_prev, vel, sizeof(vel));
        memcpy(a_prev, a, sizeof(a));
    }
    for (int i = UR_NJ - 1; i >= 0; --i) {
        tau[i] = f[i][2] + (qdd ? m->armature[i] * qdd[i] : 0.0);
        if (i > 0) {
            double fp[6];
            x_force(&X[i], f[i], fp);
            for (int r = 0; r < 6; ++r) f[i - 1][r] += fp[r];
        }
    }
}

void ur_crba(const UrModel *m, const double q[UR_NJ], double M[UR_NJ * UR_NJ]) {
    Xf X[UR_NJ];
    double Ic[UR_NJ][36];
    for (int i = 0; i < UR_NJ; ++i) {
        joint_xform(m, i, q[i], &X[i]);
        memcpy(Ic[i], m->inertia[i], sizeof(Ic[i]));
    }
    for (int i = UR_NJ - 1; i > 0; --i) x_inertia_add(&X[i], Ic[i], Ic[i - 1]);
    for (int i = 0; i < UR_NJ; ++i) {
        double F[6], Fp[6];
        for (int r = 0; r < 6; ++r) F[r] = Ic[i][r * 6 + 2];
        M[i * UR_NJ + i] = F[2] + m->armature[i];
        for (int j = i; j > 0; --j) {
            x_force(&X[j], F, Fp);
            memcpy(F, Fp, sizeof(F));
            M[i * UR_NJ + (j - 1)] = F[2];
            M[(j - 1) * UR_NJ + i] = F[2];
        }
    }
}

int ur_cholesky_solve(double A[UR_NJ * UR_NJ], double b[UR_NJ]) {
    const int n = UR_NJ;
    for (int j = 0; j < n; ++j) {
        double d = A[j * n + j];
        for (int k = 0; k < j; ++k) d -= A[j * n + k] * A[j * n + k];
        if (!(d > 0.0)) return -1;
        d = sqrt(d);
        A[j * n + j] = d;
        for (int i = j + 1; i < n; ++i) {
            double s = A[i * n + j];
            for (int k = 0; k < j; ++k) s -= A[i * n + k] * A[j * n + k];
            A[i * n + j] = s / d;
        }
    }
    for (int i = 0; i < n; ++i) { /* L y = b */
        double s = b[i];
        for (int k = 0; k < i; ++k) s -= A[i * n + k] * b[k];
        b[i] = s / A[i * n + i];
    }
    for (int i = n - 1; i >= 0; --i) { /* L^T x = y */
        double s = b[i];
        for (int k = i + 1; k < n; ++k) s -= A[k * n + i] * b[k];
        b[i] = s / A[i * n + i];
    }
    return 0;
}

void ur_tool_position(const UrModel *m, const double q[UR_NJ], double p_out[3]) {
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, p[3] = {0.0, 0.0, 0.0};
    for (int i = 0; i <= UR_NJ; ++i) {
        double Rj[9], pj[3], Rn[9];
        if (i < UR_NJ) {
            joint_rotation(m, i, q[i], Rj);
            memcpy(pj, m->place_p[i], sizeof(pj));
        } else {
            memcpy(Rj, m->tool_R, sizeof(Rj));
            memcpy(pj, m->tool_p, sizeof(pj));
        }
        for (int r = 0; r < 3; ++r) {
            p[r] += R[r * 3 + 0] * pj[0] + R[r * 3 + 1] * pj[1] + R[r * 3 + 2] * pj[2];
        }
        for (int r = 0; r < 3; ++r)
            for (int k = 0; k < 3; ++k)
                Rn[r * 3 + k] = R[r * 3 + 0] * Rj[0 * 3 + k] + R[r * 3 + 1] * Rj[1 * 3 + k] +
                                R[r * 3 + 2] * Rj[2 * 3 + k];
        memcpy(R, Rn, sizeof(R));
    }
    memcpy(p_out, p, 3 * sizeof(double));
}
