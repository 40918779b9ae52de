// Linear algebra for CVODES's Newton iterations on the angle-domain model (model stage,
// internal).
//
// NewDenseInverseSolver: a direct SUNLinearSolver for the small dense Newton matrix
// M = I − γJ. Setup factorises M by LU with partial pivoting and forms M⁻¹ once; every
// solve is then one dense matrix–vector product. CVODES sets the matrix up rarely
// (about once per 60 steps) but solves with it at every Newton iteration, so on an
// 18-state model the product (n² multiply-adds, vectorised) replaces SUNDIALS's scalar
// forward and back substitution. The Newton iteration's residual is always formed from
// the right-hand side itself, so the solve's rounding (cond(M)·ε, M is close to I
// here) changes only the convergence of the corrector, never the converged step.
//
// Block-diagonal systems, for the state integrated together with its forward
// sensitivities as one vector [y; s_1; …; s_Ns] (model/sensitivity.cc):
// NewBlockDiagMatrix stores one n × n block that stands for diag(J, …, J), and the same
// solver applies M⁻¹ to every block of the right-hand side (one n × n by n × (1+Ns)
// product). This is the Newton matrix CVODES's own simultaneous-corrector sensitivity
// method uses (the ∂(J s)/∂y coupling is left out of the iteration matrix, not out of
// the residual).
//
// UseBlockMaxNorm: replaces a serial vector's weighted RMS norm (and its clones') by
// the largest of the per-block weighted RMS norms, which is how CVODES combines the
// state's and every sensitivity's error norm when sensitivity error control is on.
#pragma once

#include <sundials/sundials_context.h>
#include <sundials/sundials_linearsolver.h>
#include <sundials/sundials_matrix.h>
#include <sundials/sundials_nvector.h>

namespace flywheel {

// Returns nullptr on allocation failure. Free with SUNLinSolFree. The matrix passed to
// setup and solve must be a SUNDenseMatrix of size n, or a NewBlockDiagMatrix(n, ·).
SUNLinearSolver NewDenseInverseSolver(int n, SUNContext ctx);

// A matrix diag(B, …, B) with `blocks` copies of one dense column-major n × n block B.
// Free with SUNMatDestroy.
SUNMatrix NewBlockDiagMatrix(int n, int blocks, SUNContext ctx);
double* BlockDiagData(SUNMatrix A);  // the block, column-major

// For the calling thread: vectors set up with UseBlockMaxNorm measure blocks of this
// length. Set before every CVODES call on such vectors.
void SetNormBlockLength(int n);
void UseBlockMaxNorm(N_Vector v);

// Enables the fused operations of a serial vector and replaces the ones CVODES's BDF
// steps spend their time in (linear sum, scale, constant, scale-add-multi, linear
// combination) by vectorised versions with the same semantics. Clones inherit them.
void UseFastSerialOps(N_Vector v);

}  // namespace flywheel
