/* Right-hand side of the positioning stage: x = [position, velocity],
 * p = [mass, viscous, coulomb, v_smooth] in the order of the spec's [parameters]. */
static void plant_rhs(const double *x, double u, double tau, const double *p, double *dx) {
    const double friction = p[1] * x[1] + p[2] * tanh(x[1] / p[3]);
    dx[0] = x[1];
    dx[1] = (u + tau - friction) / p[0];
}
