/* Right-hand side of the time-varying test plant: x = [output, clock], p = [a, w]. */
static void plant_rhs(const double *x, double u, double tau, const double *p, double *dx) {
    dx[0] = -p[0] * x[0] + (1.0 + 0.5 * sin(p[1] * x[1])) * (u + tau);
    dx[1] = 1.0;
}
