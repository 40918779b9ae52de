#include "model/dense_inverse_solver.h"

#include <nvector/nvector_serial.h>
#include <sunmatrix/sunmatrix_dense.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <new>

namespace flywheel {
namespace {

// ---- the solver -----------------------------------------------------------------------
struct Content {
  int n = 0;
  Eigen::MatrixXd inv;
  Eigen::PartialPivLU<Eigen::MatrixXd> lu;
  Eigen::MatrixXd tmp;
  sunindextype last_flag = 0;
};

Content* Get(SUNLinearSolver S) {
  return static_cast<Content*>(S->content);
}

struct BlockContent {
  int n = 0, blocks = 1;
  Eigen::MatrixXd B;
};
BlockContent* GetB(SUNMatrix A) {
  return static_cast<BlockContent*>(A->content);
}

const double* MatrixData(SUNMatrix A, int n) {
  if (SUNMatGetID(A) == SUNMATRIX_DENSE) return SM_ROWS_D(A) == n && SM_COLUMNS_D(A) == n ? SM_DATA_D(A) : nullptr;
  BlockContent* c = GetB(A);
  return c && c->n == n ? c->B.data() : nullptr;
}

SUNLinearSolver_Type GetType(SUNLinearSolver) {
  return SUNLINEARSOLVER_DIRECT;
}
SUNLinearSolver_ID GetId(SUNLinearSolver) {
  return SUNLINEARSOLVER_CUSTOM;
}
int Initialize(SUNLinearSolver S) {
  Get(S)->last_flag = 0;
  return SUNLS_SUCCESS;
}

int Setup(SUNLinearSolver S, SUNMatrix A) {
  Content* c = Get(S);
  const int n = c->n;
  const double* data = MatrixData(A, n);
  if (!data) {
    c->last_flag = -1;
    return SUNLS_ILL_INPUT;
  }
  Eigen::Map<const Eigen::MatrixXd> M(data, n, n);
  c->lu.compute(M);
  // A zero (or non-finite) pivot: report it as SUNDIALS's dense LU would, so CVODES
  // reduces the step instead of using a meaningless inverse.
  const auto& U = c->lu.matrixLU();
  for (int i = 0; i < n; ++i) {
    const double d = U(i, i);
    if (d == 0.0 || !std::isfinite(d)) {
      c->last_flag = i + 1;
      return SUNLS_LUFACT_FAIL;
    }
  }
  c->inv = c->lu.inverse();
  if (!c->inv.allFinite()) {
    c->last_flag = 1;
    return SUNLS_LUFACT_FAIL;
  }
  c->last_flag = 0;
  return SUNLS_SUCCESS;
}

int Solve(SUNLinearSolver S, SUNMatrix, N_Vector x, N_Vector b, realtype) {
  Content* c = Get(S);
  const int n = c->n;
  const long len = N_VGetLength_Serial(b);
  const long nb = len / n;
  Eigen::Map<const Eigen::MatrixXd> B(N_VGetArrayPointer(b), n, nb);
  Eigen::Map<Eigen::MatrixXd> X(N_VGetArrayPointer(x), n, nb);
  if (x == b) {
    c->tmp.noalias() = c->inv * B;
    X = c->tmp;
  } else {
    X.noalias() = c->inv * B;
  }
  c->last_flag = 0;
  return SUNLS_SUCCESS;
}

sunindextype LastFlag(SUNLinearSolver S) {
  return Get(S)->last_flag;
}

int Space(SUNLinearSolver S, long* lenrw, long* leniw) {
  const long n = Get(S)->n;
  *lenrw = 2 * n * n + n;
  *leniw = n;
  return SUNLS_SUCCESS;
}

int Free(SUNLinearSolver S) {
  if (!S) return SUNLS_SUCCESS;
  delete Get(S);
  S->content = nullptr;
  SUNLinSolFreeEmpty(S);
  return SUNLS_SUCCESS;
}

// ---- the block-diagonal matrix ----------------------------------------------------------
SUNMatrix_ID MatId(SUNMatrix) {
  return SUNMATRIX_CUSTOM;
}
SUNMatrix MatClone(SUNMatrix A) {
  return NewBlockDiagMatrix(GetB(A)->n, GetB(A)->blocks, A->sunctx);
}
void MatDestroy(SUNMatrix A) {
  if (!A) return;
  delete GetB(A);
  A->content = nullptr;
  SUNMatFreeEmpty(A);
}
int MatZero(SUNMatrix A) {
  GetB(A)->B.setZero();
  return SUNMAT_SUCCESS;
}
int MatCopy(SUNMatrix A, SUNMatrix B) {  // B = A
  GetB(B)->B = GetB(A)->B;
  return SUNMAT_SUCCESS;
}
int MatScaleAdd(realtype c, SUNMatrix A, SUNMatrix B) {  // A = cA + B
  GetB(A)->B = c * GetB(A)->B + GetB(B)->B;
  return SUNMAT_SUCCESS;
}
int MatScaleAddI(realtype c, SUNMatrix A) {  // A = cA + I
  Eigen::MatrixXd& M = GetB(A)->B;
  M *= c;
  M.diagonal().array() += 1.0;
  return SUNMAT_SUCCESS;
}
int MatSpace(SUNMatrix A, long* lenrw, long* leniw) {
  *lenrw = static_cast<long>(GetB(A)->B.size());
  *leniw = 2;
  return SUNMAT_SUCCESS;
}

// ---- the block-max norm -------------------------------------------------------------------
thread_local int tl_block = 0;

realtype BlockMaxWrmsNorm(N_Vector x, N_Vector w) {
  const long len = N_VGetLength_Serial(x);
  const double* xd = N_VGetArrayPointer(x);
  const double* wd = N_VGetArrayPointer(w);
  const long n = tl_block > 0 && len % tl_block == 0 ? tl_block : len;
  double worst = 0.0;
  for (long b0 = 0; b0 < len; b0 += n) {
    double s = 0.0;
    for (long i = b0; i < b0 + n; ++i) {
      const double v = xd[i] * wd[i];
      s += v * v;
    }
    worst = std::max(worst, s);
  }
  return std::sqrt(worst / static_cast<double>(n));
}

// ---- vectorised serial operations ---------------------------------------------------------
using Vec = Eigen::Map<Eigen::ArrayXd>;
using CVec = Eigen::Map<const Eigen::ArrayXd>;
Vec V(N_Vector v) {
  return Vec(N_VGetArrayPointer(v), N_VGetLength_Serial(v));
}
CVec CV(N_Vector v) {
  return CVec(N_VGetArrayPointer(v), N_VGetLength_Serial(v));
}

void FastLinearSum(realtype a, N_Vector x, realtype b, N_Vector y, N_Vector z) {
  V(z) = a * CV(x) + b * CV(y);
}
void FastScale(realtype c, N_Vector x, N_Vector z) {
  V(z) = c * CV(x);
}
void FastConst(realtype c, N_Vector z) {
  V(z).setConstant(c);
}
int FastScaleAddMulti(int nvec, realtype* a, N_Vector x, N_Vector* Y, N_Vector* Z) {
  const CVec xv = CV(x);
  for (int i = 0; i < nvec; ++i) V(Z[i]) = a[i] * xv + CV(Y[i]);
  return 0;
}
int FastLinearCombination(int nvec, realtype* c, N_Vector* X, N_Vector z) {
  Vec zv = V(z);
  if (X[0] == z)
    zv *= c[0];  // z may be X[0]
  else
    zv = c[0] * CV(X[0]);
  for (int i = 1; i < nvec; ++i) {
    if (X[i] == z) return -1;  // not allowed by the interface
    zv += c[i] * CV(X[i]);
  }
  return 0;
}

}  // namespace

void UseFastSerialOps(N_Vector v) {
  N_VEnableFusedOps_Serial(v, SUNTRUE);
  v->ops->nvlinearsum = FastLinearSum;
  v->ops->nvscale = FastScale;
  v->ops->nvconst = FastConst;
  v->ops->nvscaleaddmulti = FastScaleAddMulti;
  v->ops->nvlinearcombination = FastLinearCombination;
}

SUNLinearSolver NewDenseInverseSolver(int n, SUNContext ctx) {
  SUNLinearSolver S = SUNLinSolNewEmpty(ctx);
  if (!S) return nullptr;
  Content* c = new (std::nothrow) Content;
  if (!c) {
    SUNLinSolFreeEmpty(S);
    return nullptr;
  }
  c->n = n;
  c->inv = Eigen::MatrixXd::Identity(n, n);
  S->content = c;
  S->ops->gettype = GetType;
  S->ops->getid = GetId;
  S->ops->initialize = Initialize;
  S->ops->setup = Setup;
  S->ops->solve = Solve;
  S->ops->lastflag = LastFlag;
  S->ops->space = Space;
  S->ops->free = Free;
  return S;
}

SUNMatrix NewBlockDiagMatrix(int n, int blocks, SUNContext ctx) {
  SUNMatrix A = SUNMatNewEmpty(ctx);
  if (!A) return nullptr;
  BlockContent* c = new (std::nothrow) BlockContent;
  if (!c) {
    SUNMatFreeEmpty(A);
    return nullptr;
  }
  c->n = n;
  c->blocks = blocks;
  c->B = Eigen::MatrixXd::Zero(n, n);
  A->content = c;
  A->ops->getid = MatId;
  A->ops->clone = MatClone;
  A->ops->destroy = MatDestroy;
  A->ops->zero = MatZero;
  A->ops->copy = MatCopy;
  A->ops->scaleadd = MatScaleAdd;
  A->ops->scaleaddi = MatScaleAddI;
  A->ops->space = MatSpace;
  return A;
}

double* BlockDiagData(SUNMatrix A) {
  return GetB(A)->B.data();
}

void SetNormBlockLength(int n) {
  tl_block = n;
}

void UseBlockMaxNorm(N_Vector v) {
  v->ops->nvwrmsnorm = BlockMaxWrmsNorm;
}

}  // namespace flywheel
