// pincal's compiled evaluation: the per-pose loop of pincal.calibration_model in one C++ pass.
//
// Header-only use of the Pinocchio, Eigen and Boost headers shipped in the `libpinocchio`,
// `cmeel-eigen` and `cmeel-boost` wheels (build requirements of pincal): the kernel builds its
// own pinocchio::Model from a description of the twin (joint types, parents, axes) and shares
// no C++ object with the Python bindings, so no ABI has to match the installed `pin`.
//
// What it computes per configuration (same formulas as the pure-Python path, see
// pincal/calibration_model.py and pincal/residuals/pose.py):
//   T_base_ee = oMi[frame_joint] * T_joint_frame                 (Pinocchio forwardKinematics)
//   T_ref_ee  = T_ref_base * T_base_ee
//   K         = computeJointKinematicRegressor(LOCAL, T_joint_frame)   (6 x 6 nj)
//   G         = K * B_joint (columns w_joint) + B_frame (w_frame) - Ad(T_ref_ee^-1) B_base (w_base)
// and, for a measured pose set, residual [p_meas - p; L log3(R^T R_meas)] and its Jacobian
// [-R G_v; -L Jlog3(R_e) R_e^T G_w] (or -L G_w with `kinematic`).
//
// Every pose writes its own rows only, so splitting the poses across threads gives bitwise
// the same results as one thread.
//
// C interface (loaded with ctypes by pincal/kernel.py): row-major doubles, 3x4 placements as
// [R (9, row-major), t (3)].

#if __has_include(<pinocchio/multibody.hpp>)
#include <pinocchio/multibody.hpp>
#else
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#endif
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/regressor.hpp>
#include <Eigen/LU>
#include <Eigen/SVD>
#if __has_include(<pinocchio/spatial/explog.hpp>)
#include <pinocchio/spatial/explog.hpp>
#else
#include <pinocchio/spatial.hpp>
#endif

#include <algorithm>
#include <cmath>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <utility>
#include <exception>
#include <thread>
#include <vector>

namespace {

using pinocchio::SE3;
using Mat3 = Eigen::Matrix3d;
using Vec3 = Eigen::Vector3d;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

constexpr double kNearPi = 1e-6 * 1e3;  // pincal.rigid: Pinocchio's log3 within 1e-3 rad of pi
constexpr double kSmall = 1e-4;         // pincal.rigid: series below this angle

// A placement chain of the calibration model (pincal.calibration_model._Placement): slots
// [start, end) of the stacked slot values, placement N * chain (joints: T_parent_joint; the
// frame: T_joint_frame) or, for the base, T_base_ref = chain (the kernel uses its inverse).
struct Target {
  int kind;   // 0 joint, 1 measured frame, 2 base
  int joint;  // joints: twin joint index (1..nj)
  int start, end;
  SE3 N;
};

struct Kernel {
  pinocchio::Model model;
  // the calibration model's chains (pincal_kernel_set_targets), for pincal_kernel_evaluate_theta
  std::vector<Target> targets;
  std::vector<int> motions;   // per slot: 0-2 translation along x/y/z, 3-5 rotation about x/y/z
  int nparams = 0;
  std::vector<double> S_all;  // slots x parameters, row-major: slot values = S_all theta
  std::vector<SE3> joint_default;  // T_parent_joint of joints 1..nj without a target
  SE3 frame_default = SE3::Identity();
  int frame_joint = 0;
  bool has_targets = false;
  // one Data per thread, kept between calls (building one costs more than a small pass)
  mutable std::vector<std::unique_ptr<pinocchio::Data>> datas;
  // calls on one kernel from several Python threads (ctypes releases the GIL) take turns
  mutable std::mutex mutex;
};

SE3 placement_of(const double* a) {
  Mat3 R;
  R << a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8];
  return SE3(R, Vec3(a[9], a[10], a[11]));
}

Mat3 skew(const Vec3& v) {
  Mat3 S;
  S << 0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0;
  return S;
}

// pincal.rigid.log3: atan2 angle, series near 0, Pinocchio near pi.
Vec3 log3(const Mat3& R, double* angle) {
  const double tr = R.trace();
  const Vec3 vee(R(2, 1) - R(1, 2), R(0, 2) - R(2, 0), R(1, 0) - R(0, 1));
  const double s = 0.5 * vee.norm();
  const double theta = std::atan2(s, 0.5 * (tr - 1.0));
  *angle = theta;
  if (M_PI - theta < kNearPi) {
    return pinocchio::log3(R);
  }
  const double factor = theta < kSmall ? 0.5 + theta * theta / 12.0 : theta / (2.0 * s);
  return factor * vee;
}

// pincal.rigid.jlog3 with w = log3(R) given.
Mat3 jlog3(const Mat3& R, const Vec3& w) {
  const double theta = w.norm();
  if (M_PI - theta < kNearPi) {
    Mat3 J;
    pinocchio::Jlog3(R, J);
    return J;
  }
  const Mat3 S = skew(w);
  const double coef = theta < kSmall ? 1.0 / 12.0 + theta * theta / 720.0
                                     : 1.0 / (theta * theta) - (1.0 + std::cos(theta)) / (2.0 * theta * std::sin(theta));
  return Mat3::Identity() + 0.5 * S + coef * (S * S);
}

using Mat6 = Eigen::Matrix<double, 6, 6>;
using Vec6 = Eigen::Matrix<double, 6, 1>;

// A nonzero column of a twist block: the regressor block it goes through (joints), where it goes.
struct Column {
  int block;
  int out;
  Vec6 v;
};

// pincal.chain._chain: placement (R, p) of M_1(v_1) ... M_n(v_n) and its body Jacobian, column
// k = Ad[(M_{k+1} ... M_n)^-1] xi_k, written to G (6 x n, column-major).
void chain(const int* motions, const double* values, int n, Mat3& R, Vec3& p, double* G) {
  Mat3 Rt = Mat3::Identity();
  Vec3 pt = Vec3::Zero();
  for (int k = n - 1; k >= 0; --k) {
    const int axis = motions[k] % 3;
    const bool translation = motions[k] < 3;
    Eigen::Map<Vec6> g(G + 6L * k);
    Vec3 e = Vec3::Zero();
    e[axis] = 1.0;
    if (translation) {
      g.head<3>() = Rt.transpose() * e;
      g.tail<3>().setZero();
    } else {
      g.head<3>() = Rt.transpose() * e.cross(pt);
      g.tail<3>() = Rt.transpose() * e;
    }
    Mat3 Rk = Mat3::Identity();
    Vec3 pk = Vec3::Zero();
    if (translation) {
      pk[axis] = values[k];
    } else {
      const double c = std::cos(values[k]), s = std::sin(values[k]);
      const int i = (axis + 1) % 3, j = (axis + 2) % 3;
      Rk(i, i) = c;
      Rk(i, j) = -s;
      Rk(j, i) = s;
      Rk(j, j) = c;
    }
    pt = Rk * pt + pk;
    Rt = Rk * Rt;
  }
  R = Rt;
  p = pt;
}

struct Call {
  const Kernel* kernel;
  int frame_joint;
  SE3 frame_placement;
  SE3 ref_base;
  int m, nc;
  const double* Q;
  // outputs of the frame prediction (any may be null)
  double *R_out, *p_out, *G_out;
  // measured poses (p_meas null: no residual)
  const double *p_meas, *R_meas;
  double length;
  int kinematic;
  double *residual, *J, *e_p, *e_r;
  double* J_other;  // (or null) the other Jacobian: the measured one with `kinematic`, else the kinematic one
  // the nonzero columns of the pose-independent twist blocks, per kind (pincal_kernel_evaluate_theta)
  std::vector<Column> joint_cols, frame_cols, base_cols;
};

// A pose's Jacobian rows: [-R G_v; A G_w] (k = 6) or -R G_v (k = 3).
template <class Rows, class Twists>
void write_jacobian(Rows& Ji, const Mat3& mR, const Mat3& A, const Twists& G, int nc, int k) {
  for (int j = 0; j < nc; ++j) {
    const Vec3 v = mR * G.col(j).template head<3>();
    Ji(0, j) = v[0];
    Ji(1, j) = v[1];
    Ji(2, j) = v[2];
    if (k == 6) {
      const Vec3 w = A * G.col(j).template tail<3>();
      Ji(3, j) = w[0];
      Ji(4, j) = w[1];
      Ji(5, j) = w[2];
    }
  }
}

void run_range(const Call& c, pinocchio::Data& data, int begin, int end) {
  const pinocchio::Model& model = c.kernel->model;
  const int nv6 = 6 * (model.njoints - 1);
  const bool need_G = c.G_out != nullptr || (c.p_meas != nullptr && c.J != nullptr);
  // a frame on the universe (joint 0) is moved by no joint: its joint twists are zero
  const bool need_K = need_G && !c.joint_cols.empty() && c.frame_joint > 0;
  pinocchio::Data::Matrix6x K = pinocchio::Data::Matrix6x::Zero(6, nv6);
  Eigen::Matrix<double, 6, Eigen::Dynamic> G(6, c.nc);  // column-major: a parameter's twist is contiguous
  Mat6 Kb;
  const int k = (c.p_meas != nullptr && c.R_meas != nullptr) ? 6 : 3;
  for (int i = begin; i < end; ++i) {
    const Eigen::Map<const Eigen::VectorXd> q(c.Q + static_cast<std::ptrdiff_t>(i) * model.nq, model.nq);
    pinocchio::forwardKinematics(model, data, q);
    const SE3 oMf = data.oMi[c.frame_joint] * c.frame_placement;
    const Mat3 R = c.ref_base.rotation() * oMf.rotation();
    const Vec3 p = c.ref_base.rotation() * oMf.translation() + c.ref_base.translation();
    if (c.R_out != nullptr) Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(c.R_out + 9 * static_cast<std::ptrdiff_t>(i)) = R;
    if (c.p_out != nullptr) Eigen::Map<Vec3>(c.p_out + 3 * static_cast<std::ptrdiff_t>(i)) = p;
    if (need_G) {
      G.setZero();
      if (need_K) {
        pinocchio::computeJointKinematicRegressor(model, data, c.frame_joint, pinocchio::LOCAL, c.frame_placement, K);
        // the nonzero columns of B_joint only, each through the 6x6 regressor block of its joint
        int block = -1;
        for (const Column& jc : c.joint_cols) {
          if (jc.block != block) {
            block = jc.block;
            Kb = K.middleCols<6>(6 * block);
          }
          G.col(jc.out).noalias() += Kb * jc.v;
        }
      }
      for (const Column& fc : c.frame_cols) G.col(fc.out) += fc.v;
      if (!c.base_cols.empty()) {
        // Ad(T_ee_ref) with T_ee_ref = (R, p)^-1 = (R^T, -R^T p): [[Rt, skew(t) Rt], [0, Rt]]
        const Mat3 Rt = R.transpose();
        const Vec3 t = -(Rt * p);
        Mat6 Ad = Mat6::Zero();
        Ad.topLeftCorner<3, 3>() = Rt;
        Ad.bottomRightCorner<3, 3>() = Rt;
        Ad.topRightCorner<3, 3>() = skew(t) * Rt;
        for (const Column& bc : c.base_cols) G.col(bc.out).noalias() -= Ad * bc.v;
      }
      if (c.G_out != nullptr) Eigen::Map<RowMat>(c.G_out + 6 * static_cast<std::ptrdiff_t>(c.nc) * i, 6, c.nc) = G;
    }
    if (c.p_meas == nullptr) continue;
    const Vec3 ep = Eigen::Map<const Vec3>(c.p_meas + 3 * static_cast<std::ptrdiff_t>(i)) - p;
    Eigen::Map<Vec3>(c.e_p + 3 * static_cast<std::ptrdiff_t>(i)) = ep;
    double* r = c.residual + static_cast<std::ptrdiff_t>(k) * i;
    r[0] = ep[0];
    r[1] = ep[1];
    r[2] = ep[2];
    Mat3 Re, A;
    Vec3 er;
    if (k == 6) {
      const Mat3 Rm = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(c.R_meas + 9 * static_cast<std::ptrdiff_t>(i));
      Re = R.transpose() * Rm;
      double angle;
      er = log3(Re, &angle);
      Eigen::Map<Vec3>(c.e_r + 3 * static_cast<std::ptrdiff_t>(i)) = er;
      r[3] = c.length * er[0];
      r[4] = c.length * er[1];
      r[5] = c.length * er[2];
    }
    if (c.J == nullptr) continue;
    Eigen::Map<RowMat> Ji(c.J + static_cast<std::ptrdiff_t>(k) * c.nc * i, k, c.nc);
    const Mat3 mR = -R;
    Mat3 A_other;
    if (k == 6) {
      const Mat3 A_kin = -c.length * Mat3::Identity();
      const Mat3 A_meas = c.kinematic && c.J_other == nullptr ? A_kin : Mat3(-c.length * (jlog3(Re, er) * Re.transpose()));
      A = c.kinematic ? A_kin : A_meas;
      A_other = c.kinematic ? A_meas : A_kin;
    }
    write_jacobian(Ji, mR, A, G, c.nc, k);
    if (c.J_other != nullptr) {
      Eigen::Map<RowMat> Jo(c.J_other + static_cast<std::ptrdiff_t>(k) * c.nc * i, k, c.nc);
      write_jacobian(Jo, mR, A_other, G, c.nc, k);
    }
  }
}

// The poses of a call, split over at most `threads` threads (one per 1000 poses).
int run(const Call& c, const Kernel* k, int threads) {
  const int m = c.m;
  const int n = std::max(1, std::min(threads, m / 1000));
  while (static_cast<int>(k->datas.size()) < n) k->datas.emplace_back(new pinocchio::Data(k->model));
  if (n == 1) {
    run_range(c, *k->datas[0], 0, m);
    return 0;
  }
  std::vector<std::thread> pool;
  std::vector<std::exception_ptr> errors(n);
  pool.reserve(n);
  for (int t = 0; t < n; ++t) {
    const int b = static_cast<int>(static_cast<long>(m) * t / n), e = static_cast<int>(static_cast<long>(m) * (t + 1) / n);
    pinocchio::Data& data = *k->datas[t];
    try {
      pool.emplace_back([&c, &errors, &data, t, b, e] {
        try {
          run_range(c, data, b, e);
        } catch (...) {
          errors[t] = std::current_exception();
        }
      });
    } catch (...) {  // no thread could be started: finish the started ones, then fail
      for (auto& th : pool) th.join();
      return 2;
    }
  }
  for (auto& th : pool) th.join();
  for (auto& err : errors)
    if (err) return 2;
  return 0;
}

// The evaluated columns' slot maps, per kind of target (joint, frame, base): n columns, S
// (slots x n, row-major), w (where they go among the nc columns).
struct Maps {
  int n[3];
  const double* S[3];
  const int* w[3];
};

// pincal_kernel_evaluate_theta's pass (the caller holds the kernel's lock and checked the maps).
int evaluate(Kernel* k, const double* theta, int use_base, int m, const double* Q, int nc, const Maps& maps,
             double* R_out, double* p_out, double* G_out, const double* p_meas, const double* R_meas, double length,
             int kinematic, double* residual, double* J, double* e_p, double* e_r, int threads,
             double* J_other = nullptr) {
  const int nJ = maps.n[0], nF = maps.n[1], nB = maps.n[2];
  const double *SJ = maps.S[0], *SF = maps.S[1], *SB = maps.S[2];
  const int *wJ = maps.w[0], *wF = maps.w[1], *wB = maps.w[2];
  pinocchio::Model& model = k->model;
  const int nj = model.njoints - 1;
  const int slots = static_cast<int>(k->motions.size());
  std::vector<double> values(slots, 0.0);
  for (int s = 0; s < slots; ++s) {
    const double* row = k->S_all.data() + static_cast<std::ptrdiff_t>(s) * k->nparams;
    double v = 0.0;
    for (int i = 0; i < k->nparams; ++i) v += row[i] * theta[i];
    values[s] = v;
  }
  std::vector<double> gamma(6L * std::max(slots, 1));
  for (int j = 1; j <= nj; ++j) model.jointPlacements[j] = k->joint_default[j - 1];
  SE3 frame = k->frame_default, ref_base = SE3::Identity();
  for (const Target& t : k->targets) {
    Mat3 R;
    Vec3 p;
    chain(k->motions.data() + t.start, values.data() + t.start, t.end - t.start, R, p, gamma.data() + 6L * t.start);
    if (t.kind == 0) {
      model.jointPlacements[t.joint] = SE3(t.N.rotation() * R, t.N.rotation() * p + t.N.translation());
    } else if (t.kind == 1) {
      frame = SE3(t.N.rotation() * R, t.N.rotation() * p + t.N.translation());
    } else if (use_base) {
      ref_base = SE3(R.transpose(), -(R.transpose() * p));
    }
  }
  Call c{k,      k->frame_joint, frame,     ref_base, m, nc, Q, R_out, p_out, G_out, p_meas, R_meas, length,
         kinematic, residual,       J,         e_p,      e_r, J_other, {}, {}, {}};
  // twists: per kind, the columns with a nonzero twist, each from the slots of its targets
  const struct {
    int kind, n;
    const double* S;
    const int* w;
    std::vector<Column>* out;
  } kinds[3] = {{0, nJ, SJ, wJ, &c.joint_cols}, {1, nF, SF, wF, &c.frame_cols}, {2, nB, SB, wB, &c.base_cols}};
  for (const auto& kind : kinds) {
    if (kind.n <= 0) continue;
    const int blocks = kind.kind == 0 ? nj : 1;
    for (int b = 0; b < blocks; ++b) {
      for (int col = 0; col < kind.n; ++col) {
        Vec6 v = Vec6::Zero();
        for (const Target& t : k->targets) {
          if (t.kind != kind.kind || (kind.kind == 0 && t.joint != b + 1)) continue;
          for (int s = t.start; s < t.end; ++s) {
            const double a = kind.S[static_cast<std::ptrdiff_t>(s) * kind.n + col];
            if (a != 0.0) v += a * Eigen::Map<const Vec6>(gamma.data() + 6L * s);
          }
        }
        if (!v.isZero(0.0)) kind.out->push_back(Column{b, kind.w[col], v});
      }
    }
  }
  return run(c, k, threads);
}

// The columns' positions are within 0..nc-1.
bool maps_ok(const Maps& maps, int nc) {
  for (int kind = 0; kind < 3; ++kind)
    for (int j = 0; j < maps.n[kind]; ++j)
      if (maps.w[kind] == nullptr || maps.w[kind][j] < 0 || maps.w[kind][j] >= nc) return false;
  return true;
}

using Mat = Eigen::MatrixXd;
using Vec = Eigen::VectorXd;

// pincal.solvers._trial_step: the damped step (A + mu I) v = -g from z inside the box [lo, hi]
// (active set, stops on the bounds, clipping; `bounded`: whether any bound is finite), z_new
// and the predicted decrease -g.v - v.A.v / 2. Returns 0, or 1 when a damped system could not
// be solved. A is n x n, row-major (symmetric).
int damped_step(int n, const double* A_, const double* g_, const double* z_, const double* lo_, const double* hi_,
                double mu, int bounded, double* z_new, double* predicted) {
  const Mat A = Eigen::Map<const RowMat>(A_, n, n);
  const Eigen::Map<const Vec> g(g_, n), z(z_, n), lo(lo_, n), hi(hi_, n);
  auto damped_solve = [&](const Mat& M, const Vec& rhs, Vec& out) {
    Mat D = M;
    D.diagonal().array() += mu;
    Eigen::PartialPivLU<Mat> lu(D);
    out = lu.solve(rhs);
    return out.allFinite();
  };
  Vec step(n);
  if (!bounded) {
    if (!damped_solve(A, -g, step)) return 1;
  } else {
    std::vector<char> held(n);
    bool any_active = false;
    for (int i = 0; i < n; ++i) {
      held[i] = (z[i] <= lo[i] && g[i] > 0.0) || (z[i] >= hi[i] && g[i] < 0.0);
      any_active = any_active || held[i];
    }
    bool done = false;
    if (!any_active) {
      if (!damped_solve(A, -g, step)) return 1;
      done = true;
      for (int i = 0; i < n; ++i) {
        const double t = z[i] + step[i];
        if (t < lo[i] || t > hi[i]) done = false;
      }
    }
    if (!done) {
      step.setZero();
      for (int pass = 0; pass <= n; ++pass) {
        std::vector<int> free_, fixed;
        for (int i = 0; i < n; ++i) (held[i] ? fixed : free_).push_back(i);
        if (free_.empty()) break;
        const int nf = static_cast<int>(free_.size());
        Mat Af(nf, nf);
        Vec rhs(nf), vf(nf);
        for (int a = 0; a < nf; ++a) {
          double r = -g[free_[a]];
          for (int j : fixed) r -= A(free_[a], j) * step[j];
          rhs[a] = r;
          for (int b = 0; b < nf; ++b) Af(a, b) = A(free_[a], free_[b]);
        }
        if (!damped_solve(Af, rhs, vf)) return 1;
        for (int a = 0; a < nf; ++a) step[free_[a]] = vf[a];
        bool crossed = false;
        for (int i : free_) {
          const double t = z[i] + step[i];
          if (t < lo[i] || t > hi[i]) {
            step[i] = (t < lo[i] ? lo[i] : hi[i]) - z[i];
            held[i] = 1;
            crossed = true;
          }
        }
        if (!crossed) break;
      }
    }
  }
  Vec v(n);
  for (int i = 0; i < n; ++i) {
    double t = z[i] + step[i];
    if (bounded) t = std::min(std::max(t, lo[i]), hi[i]);
    z_new[i] = t;
    v[i] = t - z[i];
  }
  *predicted = -g.dot(v) - 0.5 * v.dot(A * v);
  return 0;
}

// pincal.solvers.levenberg_marquardt's loop over a pose set's pass (the caller holds the lock).
// Scaled variables z = x / s; x goes into theta at `columns` (theta_base elsewhere): x_start
// at the start (z0 = x_start / s), z s after. Every evaluation writes its rows into residual,
// J, e_p, e_r (the last evaluated point's stay).
// options = [max_iterations, gtol, xtol, ftol, ftol_rounding, min_damping, tau, trace rows];
// result = [x (nc, the point evaluated last accepted), F, iterations, evaluations, status (0
// gradient, 1 step, 2 cost, 3 stalled, 4 max_iterations), whether the buffers hold the final
// point]; trace: per iteration (up to its rows) that reaches pincal.solvers' debug line, [F,
// F_trial, predicted, rho, mu] (NaN F: none). Returns 0, or 3 when a damped system could not be
// solved or a cost, gradient or normal matrix is not finite (the caller runs the Python loop).
int levenberg_marquardt(Kernel* k, const double* theta_base, const int* columns, int use_base, int m, const double* Q,
                        int nc, const Maps& maps, const double* p_meas, const double* R_meas, double length,
                        const double* z0, const double* scale, const double* lo, const double* hi,
                        const double* x_start, const double* r0, const double* J0, int bounded, const double* options,
                        double* residual, double* J, double* e_p, double* e_r, double* result, double* trace,
                        int threads) {
  const int max_iterations = static_cast<int>(options[0]);
  const double gtol = options[1], xtol = options[2], ftol = options[3], ftol_rounding = options[4];
  const double min_damping = options[5], tau = options[6];
  const int traced = static_cast<int>(options[7]);  // rows of `trace`
  const int n = nc;
  const int k_rows = R_meas != nullptr ? 6 : 3;
  const std::ptrdiff_t rows = static_cast<std::ptrdiff_t>(k_rows) * m;
  std::vector<double> theta(theta_base, theta_base + k->nparams);
  const Eigen::Map<const Vec> s(scale, n);
  struct Linear {
    Vec z, x;  // the scaled variables and the point evaluated (x_start, or z s)
    double F;
    Mat A;
    Vec g;
    bool finite() const { return std::isfinite(F) && A.allFinite() && g.allFinite(); }
  };
  // the residual's linearisation at z (x = z s, or the start x_start): F, A = (J^T J) .* (s s^T),
  // g = (J^T r) .* s; at the start, the rows r0, J0 when given (already evaluated there)
  auto at = [&](const Vec& z, Linear& out, bool start) {
    const bool known = start && r0 != nullptr && J0 != nullptr;
    out.x.resize(n);
    for (int i = 0; i < n; ++i) out.x[i] = start ? x_start[i] : z[i] * scale[i];
    if (!known) {
      for (int i = 0; i < n; ++i) theta[columns[i]] = out.x[i];
      const int status = evaluate(k, theta.data(), use_base, m, Q, nc, maps, nullptr, nullptr, nullptr, p_meas,
                                  R_meas, length, 0, residual, J, e_p, e_r, threads);
      if (status != 0) throw std::runtime_error("evaluation failed");
    }
    const Eigen::Map<const RowMat> Jm(known ? J0 : J, rows, n);
    const Eigen::Map<const Vec> r(known ? r0 : residual, rows);
    Mat AtA = Mat::Zero(n, n);
    AtA.selfadjointView<Eigen::Lower>().rankUpdate(Jm.transpose());
    AtA.triangularView<Eigen::StrictlyUpper>() = AtA.transpose();
    out.A = AtA.array() * (s * s.transpose()).array();
    out.g = (Jm.transpose() * r).cwiseProduct(s);
    out.F = 0.5 * r.squaredNorm();
    out.z = z;
  };
  auto max_diag = [&](const Mat& A) { return n ? A.diagonal().maxCoeff() : 1.0; };
  Linear here, trial;
  at(Eigen::Map<const Vec>(z0, n), here, true);
  if (!here.finite()) return 3;  // NaN or inf: the Python loop reports what it reports
  bool final_in_buffers = r0 == nullptr || J0 == nullptr;  // (given rows are not copied into the buffers)
  double mu = tau * std::max(max_diag(here.A), 1e-300);
  const double mu_min = min_damping * mu / tau;
  double nu = 2.0;
  int evals = 1, status = 4, it = 0;
  for (int t = 0; t < traced; ++t) trace[5 * t] = std::nan("");
  Vec z_new(n);
  for (it = 1; it <= max_iterations; ++it) {
    double pg = 0.0;  // the projected gradient's largest entry
    for (int i = 0; i < n; ++i) {
      const double c = std::min(std::max(here.z[i] - here.g[i], lo[i]), hi[i]);
      pg = std::max(pg, std::abs(here.z[i] - c));
    }
    if (pg <= gtol * std::max(1.0, here.F)) {  // (F is finite here: a loop that is not falls back)
      status = 0;
      break;
    }
    double predicted = 0.0;
    // (A is symmetric to the bit: its column-major storage is its row-major one)
    if (damped_step(n, here.A.data(), here.g.data(), here.z.data(), lo, hi, mu, bounded, z_new.data(), &predicted) != 0)
      return 3;
    if ((z_new - here.z).norm() <= xtol * (here.z.norm() + xtol)) {
      status = 1;
      break;
    }
    if (nu == 2.0 && std::abs(predicted) <= ftol_rounding * here.F) {  // below rounding: not evaluated
      status = 2;
      break;
    }
    double rho = -1.0, F_trial = here.F;
    if (predicted > 0) {
      at(z_new, trial, false);
      ++evals;
      final_in_buffers = false;
      F_trial = trial.F;
      rho = (here.F - trial.F) / predicted;
    }
    if (it <= traced) {
      double* row = trace + 5L * (it - 1);
      row[0] = here.F;
      row[1] = F_trial;
      row[2] = predicted;
      row[3] = rho;
      row[4] = mu;
    }
    if (rho > 0) {
      if (!trial.finite()) return 3;  // (a finite decrease, but a NaN in J: as above)
      const bool small = here.F - trial.F <= ftol * here.F;
      std::swap(here, trial);
      final_in_buffers = true;
      mu = std::max(mu * std::max(1.0 / 3.0, 1.0 - std::pow(2.0 * rho - 1.0, 3.0)), mu_min);
      nu = 2.0;
      if (small) {
        status = 2;
        break;
      }
    } else {
      mu = mu * nu;
      nu = 2.0 * nu;
      if (mu > 1e20 * std::max(1.0, max_diag(here.A))) {
        status = 3;
        break;
      }
    }
  }
  if (it > max_iterations) it = max_iterations;
  for (int i = 0; i < n; ++i) result[i] = here.x[i];
  result[n] = here.F;
  result[n + 1] = it;
  result[n + 2] = evals;
  result[n + 3] = status;
  result[n + 4] = final_in_buffers ? 1.0 : 0.0;
  return 0;
}

}  // namespace

#define PINCAL_API __attribute__((visibility("default")))
#define PINCAL_KERNEL_ABI 7

extern "C" {

// A model of nj joints after the universe. types: 0-2 revolute X/Y/Z, 3 revolute about `axis`,
// 4-6 prismatic X/Y/Z, 7 prismatic along `axis`, 8-10 unbounded revolute X/Y/Z, 11 unbounded
// revolute about `axis`. parents[j] is the parent of joint j + 1 (0 = universe). Null on a bad
// description.
PINCAL_API void* pincal_kernel_new(int nj, const int* types, const int* parents, const double* axes) {
  try {
    std::unique_ptr<Kernel> k(new Kernel());
    pinocchio::Model& model = k->model;
    for (int j = 0; j < nj; ++j) {
      const Vec3 axis(axes[3 * j], axes[3 * j + 1], axes[3 * j + 2]);
      const int parent = parents[j];
      if (parent < 0 || parent > j) return nullptr;
      const std::string name = "j" + std::to_string(j + 1);
      const SE3 I = SE3::Identity();
      switch (types[j]) {
        case 0: model.addJoint(parent, pinocchio::JointModelRX(), I, name); break;
        case 1: model.addJoint(parent, pinocchio::JointModelRY(), I, name); break;
        case 2: model.addJoint(parent, pinocchio::JointModelRZ(), I, name); break;
        case 3: model.addJoint(parent, pinocchio::JointModelRevoluteUnaligned(axis), I, name); break;
        case 4: model.addJoint(parent, pinocchio::JointModelPX(), I, name); break;
        case 5: model.addJoint(parent, pinocchio::JointModelPY(), I, name); break;
        case 6: model.addJoint(parent, pinocchio::JointModelPZ(), I, name); break;
        case 7: model.addJoint(parent, pinocchio::JointModelPrismaticUnaligned(axis), I, name); break;
        case 8: model.addJoint(parent, pinocchio::JointModelRUBX(), I, name); break;
        case 9: model.addJoint(parent, pinocchio::JointModelRUBY(), I, name); break;
        case 10: model.addJoint(parent, pinocchio::JointModelRUBZ(), I, name); break;
        case 11: model.addJoint(parent, pinocchio::JointModelRevoluteUnboundedUnaligned(axis), I, name); break;
        default: return nullptr;
      }
    }
    return k.release();
  } catch (...) {
    return nullptr;
  }
}

PINCAL_API void pincal_kernel_free(void* kernel) { delete static_cast<Kernel*>(kernel); }

PINCAL_API int pincal_kernel_nq(const void* kernel) { return static_cast<const Kernel*>(kernel)->model.nq; }

PINCAL_API int pincal_kernel_set_targets(void* kernel, int nt, const int* kinds, const int* joints, const int* starts,
                                         const int* motions, const double* N, int nparams, const double* S_all,
                                         const double* joint_rows, int frame_joint, const double* frame_row) {
  auto* k = static_cast<Kernel*>(kernel);
  if (k == nullptr || nt < 0 || nparams < 0) return 1;
  std::lock_guard<std::mutex> lock(k->mutex);
  try {
    const int nj = k->model.njoints - 1;
    if (frame_joint < 0 || frame_joint > nj) return 1;
    std::vector<Target> targets;
    int slots = 0;
    for (int t = 0; t < nt; ++t) {
      if (kinds[t] < 0 || kinds[t] > 2 || starts[t] != slots || starts[t + 1] < starts[t]) return 1;
      if (kinds[t] == 0 && (joints[t] < 1 || joints[t] > nj)) return 1;
      targets.push_back(Target{kinds[t], joints[t], starts[t], starts[t + 1], placement_of(N + 12L * t)});
      slots = starts[t + 1];
    }
    for (int s = 0; s < slots; ++s)
      if (motions[s] < 0 || motions[s] > 5) return 1;
    k->targets = std::move(targets);
    k->motions.assign(motions, motions + slots);
    k->nparams = nparams;
    k->S_all.assign(S_all, S_all + static_cast<std::ptrdiff_t>(slots) * nparams);
    k->joint_default.clear();
    for (int j = 0; j < nj; ++j) k->joint_default.push_back(placement_of(joint_rows + 12L * j));
    k->frame_joint = frame_joint;
    k->frame_default = placement_of(frame_row);
    k->has_targets = true;
    return 0;
  } catch (...) {
    return 2;
  }
}

// One pass at parameter values theta: the chains of pincal_kernel_set_targets give the joint
// placements, the frame's, T_ref_base (with use_base) and, per kind of target, the twists of
// the evaluated columns (B_k = Gamma S_k, S_k: slots x the kind's columns, row-major; w_k:
// where they go); then the per-pose pass. Returns 0, 1 (bad argument), 2 (exception).
PINCAL_API int pincal_kernel_evaluate_theta(void* kernel, const double* theta, int use_base, int m, const double* Q,
                                            int nc, int nJ, const double* SJ, const int* wJ, int nF, const double* SF,
                                            const int* wF, int nB, const double* SB, const int* wB, double* R_out,
                                            double* p_out, double* G_out, const double* p_meas, const double* R_meas,
                                            double length, int kinematic, double* residual, double* J, double* e_p,
                                            double* e_r, int threads, double* J_other) {
  auto* k = static_cast<Kernel*>(kernel);
  if (k == nullptr || !k->has_targets || m < 0 || nc < 0) return 1;
  std::lock_guard<std::mutex> lock(k->mutex);
  const Maps maps{{nJ, nF, nB}, {SJ, SF, SB}, {wJ, wF, wB}};
  if (!maps_ok(maps, nc)) return 1;
  try {
    return evaluate(k, theta, use_base, m, Q, nc, maps, R_out, p_out, G_out, p_meas, R_meas, length, kinematic,
                    residual, J, e_p, e_r, threads, J != nullptr ? J_other : nullptr);
  } catch (...) {
    return 2;
  }
}

// pincal.identifiability.pivoted_columns: greedy Gram-Schmidt with re-orthogonalisation, the
// column of largest remaining norm first, ties (within `tie`, relative) to the earliest column.
// A (m x n, row-major) is not changed; order receives the n column positions. Returns 0, or 1
// when a step finds no usable column (NaN, or a zero column chosen): the caller falls back to
// the Python version, which reports what it reports.
PINCAL_API int pincal_pivoted_columns(int m, int n, const double* A, int rank, double tie, int* order) {
  try {
    Eigen::MatrixXd Rm = Eigen::Map<const RowMat>(A, m, n);  // column-major: columns are contiguous
    std::vector<int> left(n);
    for (int j = 0; j < n; ++j) left[j] = j;
    Eigen::VectorXd norms(n), coef(n);
    int count = 0;
    for (int step = 0; step < std::min(rank, n); ++step) {
      double best = 0.0;
      for (int j : left) {
        norms[j] = std::sqrt(Rm.col(j).squaredNorm());
        if (std::isnan(norms[j])) return 1;
        best = std::max(best, norms[j]);
      }
      if (!(best > 0.0) || !std::isfinite(best)) return 1;
      auto it = std::find_if(left.begin(), left.end(), [&](int j) { return norms[j] >= (1.0 - tie) * best; });
      if (it == left.end()) return 1;
      const int k = *it;
      const Eigen::VectorXd q = Rm.col(k) / Rm.col(k).norm();
      for (int pass = 0; pass < 2; ++pass) {
        coef.noalias() = Rm.transpose() * q;
        Rm.noalias() -= q * coef.transpose();
      }
      order[count++] = k;
      left.erase(it);
    }
    for (int j : left) order[count++] = j;
    return 0;
  } catch (...) {
    return 1;
  }
}

// pincal.solvers.levenberg_marquardt on a pose set's residual (levenberg_marquardt above).
// Packed: in = [z0, scale, lo, hi, x_start] (5 nc; scaled bounds, the start unscaled); r0, J0
// (or null): the rows at the start, already evaluated. Returns 0, 1 (bad argument), 2
// (exception), 3 (run the Python loop: a damped system not solved, or a cost, gradient or
// normal matrix that is not finite; not the loop's "stalled" status). The kernel stays locked
// for the whole loop: models sharing it wait for the solve.
PINCAL_API int pincal_kernel_lm(void* kernel, const double* theta_base, const int* columns, int use_base, int m,
                                const double* Q, int nc, int nJ, const double* SJ, const int* wJ, int nF,
                                const double* SF, const int* wF, int nB, const double* SB, const int* wB,
                                const double* p_meas, const double* R_meas, double length, const double* in,
                                const double* r0, const double* J0, int bounded, const double* options,
                                double* residual, double* J, double* e_p, double* e_r, double* result, double* trace,
                                int threads) {
  auto* k = static_cast<Kernel*>(kernel);
  if (k == nullptr || !k->has_targets || m < 0 || nc < 1 || p_meas == nullptr || options[0] < 1 || options[7] < 0)
    return 1;
  std::lock_guard<std::mutex> lock(k->mutex);
  const Maps maps{{nJ, nF, nB}, {SJ, SF, SB}, {wJ, wF, wB}};
  if (!maps_ok(maps, nc)) return 1;
  for (int i = 0; i < nc; ++i)
    if (columns[i] < 0 || columns[i] >= k->nparams) return 1;
  try {
    return levenberg_marquardt(k, theta_base, columns, use_base, m, Q, nc, maps, p_meas, R_meas, length, in, in + nc,
                               in + 2 * nc, in + 3 * nc, in + 4 * nc, r0, J0, bounded, options, residual, J, e_p, e_r,
                               result, trace, threads);
  } catch (...) {
    return 2;
  }
}

// pincal.solvers._trial_step (damped_step), for the Python loop.
// Packed: in = [A (n*n), g, z, lo, hi], out = [z_new (n), predicted].
PINCAL_API int pincal_lm_step(int n, const double* in, double mu, int bounded, double* out) {
  const double *A = in, *g = in + static_cast<std::ptrdiff_t>(n) * n, *z = g + n, *lo = z + n, *hi = lo + n;
  try {
    return damped_step(n, A, g, z, lo, hi, mu, bounded, out, out + n);
  } catch (...) {
    return 1;
  }
}

// pincal.frames.register_frames' alternation: `iterations` times, the rotation R of the Kabsch
// registration of the measured points P (m x 3; P0 = P centred) onto pb + Rb t, then the tool
// point t = (A_pinv vec(P R^T - pb))[:3] (A_pinv: 6 x 3m, row-major). t (3) is read and written.
PINCAL_API int pincal_register_loop(int m, const double* P_, const double* P0_, const double* pb_, const double* Rb_,
                                    const double* A_pinv_, int iterations, double* t_) {
  try {
    using RowN3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
    const Eigen::Map<const RowN3> P(P_, m, 3), P0(P0_, m, 3), pb(pb_, m, 3);
    const Eigen::Map<const RowMat> A_pinv(A_pinv_, 6, 3L * m);
    Vec3 t(t_[0], t_[1], t_[2]);
    RowN3 b(m, 3);
    Eigen::VectorXd y(3L * m);
    for (int it = 0; it < iterations; ++it) {
      for (int i = 0; i < m; ++i) {
        const Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> Rb(Rb_ + 9L * i);
        b.row(i) = (pb.row(i).transpose() + Rb * t).transpose();
      }
      const Eigen::RowVector3d cb = b.colwise().mean();
      const Mat3 H = P0.transpose() * (b.rowwise() - cb);
      Eigen::JacobiSVD<Mat3> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
      const Mat3 U = svd.matrixU(), V = svd.matrixV();
      Mat3 D = Mat3::Identity();
      if ((V * U.transpose()).determinant() < 0.0) D(2, 2) = -1.0;
      const Mat3 R = V * D * U.transpose();
      for (int i = 0; i < m; ++i) {
        const Vec3 q = R * P.row(i).transpose() - pb.row(i).transpose();
        y.segment<3>(3L * i) = q;
      }
      t = (A_pinv.topRows<3>() * y);
      if (!t.allFinite()) return 1;
    }
    t_[0] = t[0];
    t_[1] = t[1];
    t_[2] = t[2];
    return 0;
  } catch (...) {
    return 1;
  }
}

// The C interface's version: pincal/kernel.py loads a library only when it matches its own.
PINCAL_API int pincal_kernel_abi() { return PINCAL_KERNEL_ABI; }

}  // extern "C"
