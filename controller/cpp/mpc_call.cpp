// The MPC's per-call work around Crocoddyl's FDDP, in C++ over the problem and solver
// that controller/mpc.py builds in Python: the nodes' position references on the path,
// the warm start (the last plan's controls shifted by the elapsed time, rolled out from
// the measured state), the solve, the plan copied out. Each step is the Python path's
// arithmetic in its order, so the plans are the same bit for bit; only the solve's first
// evaluation of the nodes is not repeated (``RolledOutFddp``).
#include <time.h>

#include <algorithm>
#include <boost/python.hpp>
#include <chrono>
#include <cmath>
#include <stdexcept>
#include <string>
#include <crocoddyl/core/optctrl/shooting.hpp>
#include <crocoddyl/core/solvers/fddp.hpp>
#include <crocoddyl/multibody/residuals/frame-translation.hpp>
#include <eigenpy/eigenpy.hpp>
#include <vector>

#include "native.hpp"

namespace bp = boost::python;
using Eigen::VectorXd;
using twin_cosim::RowMatrix;
using Translation = crocoddyl::ResidualModelFrameTranslationTpl<double>;

namespace {

double thread_seconds() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

RowMatrix stacked(const std::vector<VectorXd>& rows) {
  RowMatrix m(rows.size(), rows.empty() ? 0 : rows[0].size());
  for (std::size_t i = 0; i < rows.size(); ++i) m.row(i) = rows[i];
  return m;
}

// controller.trajectories.Trajectory.positions: a closed polygon through the vertices at
// constant speed over the duration, or a circle.
struct Path {
  RowMatrix vertices, sides;  // (k+1, 3), (k, 3): sides[i] = vertices[i+1] - vertices[i]
  double duration = 1.0;
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  double radius = 0.0;  // > 0: a circle in the plane of axes (i, j)
  int i = 0, j = 1;

  Eigen::Vector3d at(double t) const {
    double phi = t / duration;
    phi = phi < 0.0 ? 0.0 : (phi > 1.0 ? 1.0 : phi);
    if (radius > 0.0) {
      const double ang = 2.0 * M_PI * phi;
      Eigen::Vector3d p = center;
      p[i] += radius * std::cos(ang);
      p[j] += radius * std::sin(ang);
      return p;
    }
    const long k = vertices.rows() - 1;
    const double s = phi * k;
    const long seg = std::min(static_cast<long>(s), k - 1);
    const double frac = s - seg;
    return (vertices.row(seg) + frac * sides.row(seg)).transpose();
  }
};

// FDDP that can take its first iteration's node evaluations from the rollout before it.
// A warm start rolled out by the problem (``ShootingProblem::rollout``: per node calc,
// then x_{k+1} = xnext) leaves every node's data as ``problem.calc(xs, us)`` would, and
// FDDP's first ``calcDiff`` begins with exactly that calc: with ``reuse_rollout`` set it
// is skipped once, the rest of SolverDDP::calcDiff as Crocoddyl 3.2.1 has it.
class RolledOutFddp : public crocoddyl::SolverFDDP {
 public:
  explicit RolledOutFddp(std::shared_ptr<crocoddyl::ShootingProblem> problem)
      : crocoddyl::SolverFDDP(problem) {}

  bool reuse_rollout = false;

  double calcDiff() override {
    if (!(iter_ == 0 && reuse_rollout)) return crocoddyl::SolverFDDP::calcDiff();
    reuse_rollout = false;
    cost_ = problem_->calcDiff(xs_, us_);
    ffeas_ = computeDynamicFeasibility();
    gfeas_ = computeInequalityFeasibility();
    hfeas_ = computeEqualityFeasibility();
    return cost_;
  }
};

class MpcCall {
 public:
  MpcCall(bp::object problem, bp::object solver, bp::list translations, RowMatrix vertices,
          double duration, Eigen::Vector3d center, double radius, int i, int j,
          VectorXd node_offsets)
      : problem_obj_(problem),
        solver_obj_(solver),
        problem_(bp::extract<crocoddyl::ShootingProblem&>(problem)()),
        solver_(bp::extract<RolledOutFddp&>(solver)()),
        offsets_(std::move(node_offsets)) {
    for (bp::ssize_t k = 0; k < bp::len(translations); ++k) {
      bp::object r = translations[k];
      residual_objs_.push_back(r);
      translations_.push_back(&bp::extract<Translation&>(r)());
    }
    path_.vertices = std::move(vertices);
    const long k = path_.vertices.rows() - 1;
    path_.sides = path_.vertices.bottomRows(k) - path_.vertices.topRows(k);
    path_.duration = duration;
    path_.center = center;
    path_.radius = radius;
    path_.i = i;
    path_.j = j;
    if (translations_.size() > static_cast<std::size_t>(offsets_.size()) || path_.vertices.rows() < 2)
      throw std::invalid_argument("MpcCall: a node offset for every reference, two vertices");
    us_.resize(problem_.get_T());
    xs_.resize(problem_.get_T() + 1);
  }

  // One call at time t from state x; the last plan's controls `last_us`, `shift` nodes
  // ago (node i reads the shifted controls between rows i0 and i0 + 1, the last held).
  bp::tuple solve(double t, const VectorXd& x, const RowMatrix& last_us, double shift,
                  std::size_t max_iter) {
    const long n = static_cast<long>(us_.size());
    if (last_us.rows() != n || n < 2)  // checked before the problem is touched
      throw std::invalid_argument("MpcCall.solve: last_us needs one row per node (" +
                                  std::to_string(n) + ")");
    for (std::size_t k = 0; k < translations_.size(); ++k)
      translations_[k]->set_reference(path_.at(t + offsets_[k]));
    problem_.set_x0(x);
    for (long k = 0; k < n; ++k) {
      const double s = std::min(static_cast<double>(k) + shift, static_cast<double>(n - 1));
      const long i0 = std::min(static_cast<long>(s), n - 2);
      const double frac = s - i0;
      const auto u0 = last_us.row(i0);
      us_[k] = (u0 + frac * (last_us.row(i0 + 1) - u0)).transpose();
    }
    // The solve's time spans the rollout: its node evaluations are the solve's first.
    const auto start = std::chrono::steady_clock::now();
    const double cpu_start = thread_seconds();
    problem_.rollout(us_, xs_);
    solver_.reuse_rollout = true;
    struct Unset {  // the flag never outlives this solve, however it ends
      bool& flag;
      ~Unset() { flag = false; }
    } unset{solver_.reuse_rollout};
    const bool converged = solver_.solve(xs_, us_, max_iter, true, NAN);
    const double elapsed =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    const double cpu = thread_seconds() - cpu_start;
    RowMatrix us = stacked(solver_.get_us());
    const double cost = solver_.get_cost();
    // MpcSolution.finite: its cost (twice Crocoddyl's) and every control finite
    const bool finite = std::isfinite(2.0 * cost) && us.allFinite();
    return bp::make_tuple(stacked(solver_.get_xs()), us, cost, solver_.get_iter(), converged,
                          elapsed, cpu, finite);
  }

  // The path's position at each time (as Trajectory.positions).
  RowMatrix positions(const VectorXd& t) const {
    RowMatrix p(t.size(), 3);
    for (long k = 0; k < t.size(); ++k) p.row(k) = path_.at(t[k]).transpose();
    return p;
  }

 private:
  bp::object problem_obj_, solver_obj_;  // keep the Python objects (and so these) alive
  std::vector<bp::object> residual_objs_;
  crocoddyl::ShootingProblem& problem_;
  RolledOutFddp& solver_;
  std::vector<Translation*> translations_;
  Path path_;
  VectorXd offsets_;
  std::vector<VectorXd> us_, xs_;
};

}  // namespace

void twin_cosim::expose_mpc_call() {
  bp::class_<RolledOutFddp, bp::bases<crocoddyl::SolverFDDP>, std::shared_ptr<RolledOutFddp>,
             boost::noncopyable>(
      "RolledOutFddp",
      "Crocoddyl's SolverFDDP; MpcCall's solve reuses its rollout's node evaluations.",
      bp::init<std::shared_ptr<crocoddyl::ShootingProblem>>(bp::args("self", "problem")));
  bp::class_<MpcCall, boost::noncopyable>(
      "MpcCall",
      bp::init<bp::object, bp::object, bp::list, RowMatrix, double, Eigen::Vector3d, double,
               int, int, VectorXd>(bp::args("self", "problem", "solver", "translations",
                                            "vertices", "duration", "center", "radius", "i",
                                            "j", "node_offsets")))
      .def("solve", &MpcCall::solve, bp::args("self", "t", "x", "last_us", "shift", "max_iter"))
      .def("positions", &MpcCall::positions, bp::args("self", "t"));
}
