/* The C limit of issue 17 point 2: RK4 of truth plant + PID, written by hand from the equations
   (the same ones as benchmarks/bench_simulation.py's numpy_pid_rhs, independent of ehopt's CasADi
   model). States x = [y, v, p1, p2, z]; every n_sub steps it records the 11 values a
   SimulationResult holds per sample: the 5 states and x1d, error = y - x1d, u (saturated),
   u_command, load f_d, load pressure p1 - p2. */
#include <math.h>

enum { A, V01, V02, M, B, BETA, CT, KU, PS, PR, AF, VF, UMAX, DELTA2, AMP, W, C, FS, TS, R, FW,
       WW, TW, SIGN, KP, KI, KD, NQ };

static double sr(double dp, const double* q) { return dp / sqrt(sqrt(dp * dp + q[DELTA2])); }

static void signals(double t, const double* q, double* x1d, double* x1d_dot, double* fd) {
  const double decay = exp(-q[C] * t * t * t), s = sin(q[W] * t);
  *x1d = q[AMP] * s * (1.0 - decay);
  *x1d_dot = q[AMP] * (q[W] * cos(q[W] * t) * (1.0 - decay) + s * 3.0 * q[C] * t * t * decay);
  const double tau = t - q[TS];
  *fd = (tau >= 0 ? q[FS] * (1.0 - exp(-q[R] * tau * tau * tau)) : 0.0)
      + (t >= q[TW] ? q[FW] * sin(q[WW] * t) : 0.0);
}

static double command(const double* x, double x1d, double x1d_dot, const double* q) {
  return q[KP] * (x1d - x[0]) + q[KI] * x[4] + q[KD] * (x1d_dot - x[1]);
}

static double saturate(double u, const double* q) {
  return u > q[UMAX] ? q[UMAX] : (u < -q[UMAX] ? -q[UMAX] : u);
}

/* sg = (x1d, x1d_dot, f_d) at the stage time: evaluated once per distinct stage time */
static void rhs(const double* sg, const double* x, const double* q, double* dx) {
  const double x1d = sg[0], x1d_dot = sg[1], fd = sg[2];
  const double u = saturate(command(x, x1d, x1d_dot, q), q);
  double lam1, lam2;
  if (u >= 0) { lam1 = sr(q[PS] - x[2], q); lam2 = sr(x[3] - q[PR], q); }
  else        { lam1 = sr(x[2] - q[PR], q); lam2 = sr(q[PS] - x[3], q); }
  const double pl = x[2] - x[3];
  dx[0] = x[1];
  dx[1] = (q[A] * pl - q[B] * x[1] - q[AF] * tanh(x[1] / q[VF]) + q[SIGN] * fd) / q[M];
  dx[2] = q[BETA] / (q[V01] + q[A] * x[0]) * (-q[A] * x[1] - q[CT] * pl + q[KU] * u * lam1);
  dx[3] = q[BETA] / (q[V02] - q[A] * x[0]) * (q[A] * x[1] + q[CT] * pl - q[KU] * u * lam2);
  dx[4] = x1d - x[0];
}

/* x (5 values) is advanced in place through n_out samples of n_sub steps of size h from t = 0;
   Y receives 11 values per sample. */
int hand_pid_rk4(const double* q, double h, long n_out, long n_sub, double* x, double* Y) {
  double k1[5], k2[5], k3[5], k4[5], xs[5], s0[3], sh[3], s1[3];
  signals(0.0, q, s0, s0 + 1, s0 + 2);
  for (long k = 0; k < n_out; ++k) {
    for (long j = 0; j < n_sub; ++j) {
      const double t = (double) (k * n_sub + j) * h;
      signals(t + 0.5 * h, q, sh, sh + 1, sh + 2);
      signals(t + h, q, s1, s1 + 1, s1 + 2);
      rhs(s0, x, q, k1);
      for (int i = 0; i < 5; ++i) xs[i] = x[i] + 0.5 * h * k1[i];
      rhs(sh, xs, q, k2);
      for (int i = 0; i < 5; ++i) xs[i] = x[i] + 0.5 * h * k2[i];
      rhs(sh, xs, q, k3);
      for (int i = 0; i < 5; ++i) xs[i] = x[i] + h * k3[i];
      rhs(s1, xs, q, k4);
      for (int i = 0; i < 5; ++i) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
      for (int i = 0; i < 3; ++i) s0[i] = s1[i];
    }
    const double x1d = s0[0], x1d_dot = s0[1], fd = s0[2];
    const double uc = command(x, x1d, x1d_dot, q);
    double* y = Y + 11 * k;
    for (int i = 0; i < 5; ++i) y[i] = x[i];
    y[5] = x1d; y[6] = x[0] - x1d; y[7] = saturate(uc, q); y[8] = uc; y[9] = fd;
    y[10] = x[2] - x[3];
  }
  return 0;
}
