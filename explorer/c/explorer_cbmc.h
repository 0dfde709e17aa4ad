/* explorer_cbmc.h: helpers shared by the CBMC harnesses that explorer.verify generates.
 *
 * Part of the explorer package (package data); the harnesses include it and CBMC finds it
 * through -I. These are verification-only constructs (nondeterministic values and
 * assumptions), never part of a real build.
 *
 * explorer_real is the arithmetic of the program checked: double (IEEE binary64), or, when
 * the harness defines EXPLORER_FIXED_WIDTH and EXPLORER_FIXED_FRACTION, CBMC's fixed-point
 * type __CPROVER_fixedbv[W][F] (W bits, F of them after the binary point).
 */
#ifndef EXPLORER_CBMC_H
#define EXPLORER_CBMC_H

#ifdef EXPLORER_FIXED_WIDTH
typedef __CPROVER_fixedbv[EXPLORER_FIXED_WIDTH][EXPLORER_FIXED_FRACTION] explorer_real;
/* Holds the exact square of a difference of two explorer_real values (the ball's test). */
typedef __CPROVER_fixedbv[EXPLORER_FIXED_WIDTH + EXPLORER_FIXED_FRACTION][2 * EXPLORER_FIXED_FRACTION] explorer_wide;
#else
typedef double explorer_real;
typedef double explorer_wide;
#endif

explorer_real nondet_explorer_real(void);

/* A nondeterministic value r with |r - approx| <= err.
 *
 * double: the test is done in double and rounding is monotone, so every r whose exact
 * distance to approx is at most err (a double) satisfies fl(r - approx) <= err: the set
 * allowed is a superset of the exact interval. fixed point: the subtraction is exact. */
static explorer_real explorer_enclose(explorer_real approx, explorer_real err) {
    explorer_real r = nondet_explorer_real();
    explorer_real diff = r - approx;
    __CPROVER_assume(diff <= err && diff >= -err);
    return r;
}

/* Fixed point: approx + e for a nondeterministic |e| <= err: the same set as
 * explorer_enclose (fixed-point addition is exact), but the assumption is on e alone, so
 * CBMC's slicer drops the whole computation of approx when the result is not used. */
static explorer_real explorer_perturb(explorer_real approx, explorer_real err) {
    explorer_real e = nondet_explorer_real();
    __CPROVER_assume(e <= err && e >= -err);
    return approx + e;
}

/* A nondeterministic value in [lo, hi]. */
static explorer_real explorer_between(explorer_real lo, explorer_real hi) {
    explorer_real v = nondet_explorer_real();
    __CPROVER_assume(v >= lo && v <= hi);
    return v;
}

static explorer_real explorer_fabs(explorer_real v) {
    return v < 0 ? -v : v;
}

#endif
