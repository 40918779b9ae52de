// The linear algebra the CVODES workspaces use (model/dense_inverse_solver.h): the
// inverse-based direct solver on dense and block-diagonal matrices, its failure on a
// singular matrix, the block-max error norm, and the vectorised serial operations
// against SUNDIALS's own serial implementations.
#include <gtest/gtest.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunmatrix/sunmatrix_dense.h>

#include <Eigen/Dense>
#include <cmath>
#include <random>
#include <vector>

#include "model/dense_inverse_solver.h"

namespace flywheel {
namespace {

struct Ctx {
  SUNContext c = nullptr;
  Ctx() { SUNContext_Create(nullptr, &c); }
  ~Ctx() { SUNContext_Free(&c); }
};

Eigen::MatrixXd NewtonLike(int n, unsigned seed) {
  std::mt19937 g(seed);
  std::normal_distribution<double> N(0.0, 1.0);
  Eigen::MatrixXd J(n, n);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) J(i, j) = N(g);
  return Eigen::MatrixXd::Identity(n, n) - 0.3 * J;  // I − γJ
}

TEST(DenseInverseSolver, SolvesDenseSystemsAsLu) {
  Ctx ctx;
  const int n = 18;
  const Eigen::MatrixXd M = NewtonLike(n, 3);
  SUNMatrix A = SUNDenseMatrix(n, n, ctx.c);
  Eigen::Map<Eigen::MatrixXd>(SM_DATA_D(A), n, n) = M;
  SUNLinearSolver LS = NewDenseInverseSolver(n, ctx.c);
  ASSERT_NE(LS, nullptr);
  EXPECT_EQ(SUNLinSolGetType(LS), SUNLINEARSOLVER_DIRECT);
  ASSERT_EQ(SUNLinSolInitialize(LS), SUNLS_SUCCESS);
  ASSERT_EQ(SUNLinSolSetup(LS, A), SUNLS_SUCCESS);
  N_Vector b = N_VNew_Serial(n, ctx.c), x = N_VNew_Serial(n, ctx.c);
  Eigen::Map<Eigen::VectorXd> bv(N_VGetArrayPointer(b), n), xv(N_VGetArrayPointer(x), n);
  bv = Eigen::VectorXd::LinSpaced(n, -1.0, 2.0);
  const Eigen::VectorXd ref = M.partialPivLu().solve(bv);
  ASSERT_EQ(SUNLinSolSolve(LS, A, x, b, 0.0), SUNLS_SUCCESS);
  EXPECT_LT((xv - ref).norm(), 1e-13 * ref.norm());
  // In place (x = b), as CVODES may call it.
  ASSERT_EQ(SUNLinSolSolve(LS, A, b, b, 0.0), SUNLS_SUCCESS);
  EXPECT_LT((bv - ref).norm(), 1e-13 * ref.norm());
  // A singular matrix is a factorisation failure (CVODES then retries a smaller step).
  Eigen::Map<Eigen::MatrixXd> Am(SM_DATA_D(A), n, n);
  Am.row(4).setZero();
  Am.col(4).setZero();
  EXPECT_EQ(SUNLinSolSetup(LS, A), SUNLS_LUFACT_FAIL);
  EXPECT_GT(SUNLinSolLastFlag(LS), 0);
  N_VDestroy(b);
  N_VDestroy(x);
  SUNLinSolFree(LS);
  SUNMatDestroy(A);
}

TEST(DenseInverseSolver, BlockDiagonalSystemSolvesEveryBlock) {
  Ctx ctx;
  const int n = 7, blocks = 4;
  const Eigen::MatrixXd B = NewtonLike(n, 11);
  SUNMatrix A = NewBlockDiagMatrix(n, blocks, ctx.c);
  ASSERT_NE(A, nullptr);
  // What CVODES does with it: zero, fill J, save a copy, form I − γJ.
  ASSERT_EQ(SUNMatZero(A), SUNMAT_SUCCESS);
  Eigen::Map<Eigen::MatrixXd> Bm(BlockDiagData(A), n, n);
  const Eigen::MatrixXd J = (Eigen::MatrixXd::Identity(n, n) - B) / 0.3;
  Bm = J;
  SUNMatrix saved = SUNMatClone(A);
  ASSERT_EQ(SUNMatCopy(A, saved), SUNMAT_SUCCESS);
  ASSERT_EQ(SUNMatScaleAddI(-0.3, A), SUNMAT_SUCCESS);
  EXPECT_LT((Bm - B).norm(), 1e-14 * B.norm());
  EXPECT_LT((Eigen::Map<Eigen::MatrixXd>(BlockDiagData(saved), n, n) - J).norm(), 1e-15 * J.norm());
  SUNLinearSolver LS = NewDenseInverseSolver(n, ctx.c);
  ASSERT_EQ(SUNLinSolSetup(LS, A), SUNLS_SUCCESS);
  N_Vector b = N_VNew_Serial(n * blocks, ctx.c), x = N_VNew_Serial(n * blocks, ctx.c);
  Eigen::Map<Eigen::MatrixXd> bm(N_VGetArrayPointer(b), n, blocks), xm(N_VGetArrayPointer(x), n, blocks);
  for (int k = 0; k < blocks; ++k)
    bm.col(k) = Eigen::VectorXd::Constant(n, 1.0 + k) + Eigen::VectorXd::LinSpaced(n, 0, k);
  ASSERT_EQ(SUNLinSolSolve(LS, A, x, b, 0.0), SUNLS_SUCCESS);
  const Eigen::MatrixXd ref = B.partialPivLu().solve(bm);
  EXPECT_LT((xm - ref).norm(), 1e-13 * ref.norm());
  N_VDestroy(b);
  N_VDestroy(x);
  SUNLinSolFree(LS);
  SUNMatDestroy(saved);
  SUNMatDestroy(A);
}

TEST(BlockMaxNorm, IsTheLargestBlockRms) {
  Ctx ctx;
  const int n = 3, blocks = 3;
  N_Vector x = N_VNew_Serial(n * blocks, ctx.c), w = N_VNew_Serial(n * blocks, ctx.c);
  UseBlockMaxNorm(x);
  N_Vector y = N_VClone(x);  // clones keep the norm
  double* xd = N_VGetArrayPointer(x);
  const double vals[9] = {1, 1, 1, 3, 0, 4, 0.5, 0.5, 0.5};
  for (int i = 0; i < 9; ++i) xd[i] = vals[i];
  N_VConst(2.0, w);
  SetNormBlockLength(n);
  // Blocks' RMS: 1, sqrt(25/3), 0.5; times the weight 2.
  EXPECT_NEAR(N_VWrmsNorm(x, w), 2.0 * std::sqrt(25.0 / 3.0), 1e-14);
  N_VScale(1.0, x, y);
  EXPECT_NEAR(N_VWrmsNorm(y, w), 2.0 * std::sqrt(25.0 / 3.0), 1e-14);
  // The whole-vector RMS (SUNDIALS's) is smaller: the max is the stricter test.
  N_Vector plain = N_VNew_Serial(n * blocks, ctx.c);
  N_VScale(1.0, x, plain);
  EXPECT_LT(N_VWrmsNorm(plain, w), N_VWrmsNorm(x, w));
  // One block: the ordinary WRMS norm.
  SetNormBlockLength(n * blocks);
  EXPECT_NEAR(N_VWrmsNorm(x, w), N_VWrmsNorm(plain, w), 1e-14);
  SetNormBlockLength(0);
  N_VDestroy(x);
  N_VDestroy(y);
  N_VDestroy(w);
  N_VDestroy(plain);
}

TEST(FastSerialOps, MatchSundialsSerialOperations) {
  Ctx ctx;
  const int n = 37;
  std::mt19937 g(5);
  std::uniform_real_distribution<double> U(-2.0, 2.0);
  auto fill = [&](N_Vector v) {
    for (int i = 0; i < n; ++i) N_VGetArrayPointer(v)[i] = U(g);
  };
  auto diff = [&](N_Vector a, N_Vector b) {
    double d = 0;
    for (int i = 0; i < n; ++i) d = std::max(d, std::abs(N_VGetArrayPointer(a)[i] - N_VGetArrayPointer(b)[i]));
    return d;
  };
  N_Vector ref = N_VNew_Serial(n, ctx.c), fast = N_VNew_Serial(n, ctx.c);
  N_VEnableFusedOps_Serial(ref, SUNTRUE);
  UseFastSerialOps(fast);
  std::vector<N_Vector> R(4), F(4), RY(3), FY(3), RZ(3), FZ(3);
  for (int k = 0; k < 4; ++k) {
    R[k] = N_VClone(ref);
    F[k] = N_VClone(fast);
    fill(R[k]);
    N_VScale_Serial(1.0, R[k], F[k]);
  }
  for (int k = 0; k < 3; ++k) {
    RY[k] = N_VClone(ref);
    FY[k] = N_VClone(fast);
    RZ[k] = N_VClone(ref);
    FZ[k] = N_VClone(fast);
    fill(RY[k]);
    N_VScale_Serial(1.0, RY[k], FY[k]);
  }
  N_VLinearSum(0.7, R[0], -1.3, R[1], ref);
  N_VLinearSum(0.7, F[0], -1.3, F[1], fast);
  EXPECT_LT(diff(ref, fast), 1e-15);
  N_VLinearSum(1.0, R[2], 1.0, R[0], R[0]);  // aliased output
  N_VLinearSum(1.0, F[2], 1.0, F[0], F[0]);
  EXPECT_LT(diff(R[0], F[0]), 1e-15);
  N_VScale(-2.5, R[1], ref);
  N_VScale(-2.5, F[1], fast);
  EXPECT_LT(diff(ref, fast), 1e-15);
  N_VConst(3.25, ref);
  N_VConst(3.25, fast);
  EXPECT_EQ(diff(ref, fast), 0.0);
  double a[3] = {0.5, -1.0, 2.0};
  ASSERT_EQ(N_VScaleAddMulti(3, a, R[3], RY.data(), RZ.data()), 0);
  ASSERT_EQ(N_VScaleAddMulti(3, a, F[3], FY.data(), FZ.data()), 0);
  for (int k = 0; k < 3; ++k) EXPECT_LT(diff(RZ[k], FZ[k]), 1e-15);
  double c[4] = {1.5, -0.25, 0.75, 2.0};
  ASSERT_EQ(N_VLinearCombination(4, c, R.data(), ref), 0);
  ASSERT_EQ(N_VLinearCombination(4, c, F.data(), fast), 0);
  EXPECT_LT(diff(ref, fast), 1e-14);
  // z = X[0] is allowed.
  ASSERT_EQ(N_VLinearCombination(4, c, R.data(), R[0]), 0);
  ASSERT_EQ(N_VLinearCombination(4, c, F.data(), F[0]), 0);
  EXPECT_LT(diff(R[0], F[0]), 1e-14);
  for (auto* v : {&R, &F, &RY, &FY, &RZ, &FZ})
    for (N_Vector x : *v) N_VDestroy(x);
  N_VDestroy(ref);
  N_VDestroy(fast);
}

}  // namespace
}  // namespace flywheel
