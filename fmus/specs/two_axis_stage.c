/* Right-hand side of the two-axis stage: x = [y1, y2, qf, v1, v2, vf] (carriage positions and velocities
 * relative to the frame, frame position and velocity), u = [u1, u2] (motor forces between carriage and
 * frame), tau a force on carriage 1; p = [m1, m2, m_frame, b1, b2, k_frame, c_frame] in the order of the
 * spec's [parameters]. */
static void plant_rhs(const double *x, const double *u, double tau, const double *p, double *dx) {
    const double friction1 = p[3] * x[3], friction2 = p[4] * x[4];
    const double frame = (-p[5] * x[2] - p[6] * x[5] - u[0] - u[1] + friction1 + friction2) / p[2];
    dx[0] = x[3];
    dx[1] = x[4];
    dx[2] = x[5];
    dx[3] = (u[0] + tau - friction1) / p[0] - frame;
    dx[4] = (u[1] - friction2) / p[1] - frame;
    dx[5] = frame;
}
