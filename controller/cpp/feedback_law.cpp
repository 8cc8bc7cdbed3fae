// The 500 Hz feedback law of controller/feedback.py (its docstring has the formula), over
// the Python Pinocchio model: the plan point, tool0's Jacobians at q and q*, the terms
// summed in the Python path's order, the saturation and gravity.
#include <boost/python.hpp>
#include <eigenpy/eigenpy.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>

#include <algorithm>
#include <deque>
#include <utility>
#include <stdexcept>
#include <memory>
#include <string>
#include <vector>

#include "native.hpp"

namespace bp = boost::python;
using Eigen::Vector3d;
using Eigen::VectorXd;
using twin_cosim::Buffer;
using twin_cosim::RowMatrix;
using Matrix6x = Eigen::Matrix<double, 6, Eigen::Dynamic>;
using In = Eigen::Ref<const VectorXd>;
using Out = Eigen::Ref<VectorXd>;

namespace {

class FeedbackCall : public twin_cosim::Kernel {
 public:
  FeedbackCall(bp::object model, std::size_t tool_id, double kp, double kd, const Vector3d& kp_c,
               const Vector3d& kd_c, const VectorXd& tau_max, bool hold)
      : model_obj_(model),
        model_(bp::extract<pinocchio::Model&>(model)()),
        data_(model_),
        data_star_(model_),
        fid_(tool_id),
        kp_(kp),
        kd_(kd),
        kp_c_(kp_c),
        kd_c_(kd_c),
        tau_max_(tau_max),
        hold_(hold),
        J_(Matrix6x::Zero(6, model_.nv)),
        J_star_(Matrix6x::Zero(6, model_.nv)) {}

  // The 500 Hz step over arrays bound once (q, v in; tau, u_sat, p, saturated out):
  // saturated[0] 1.0 when u~ saturated, else 0.0. Binding forgets the published plans.
  void bind(bp::object q, bp::object v, bp::object tau, bp::object u_sat, bp::object p,
            bp::object saturated) {
    const Py_ssize_t nq = model_.nq, nv = model_.nv;
    std::vector<std::unique_ptr<Buffer>> bound;
    bound.emplace_back(std::make_unique<Buffer>(q, nq, "q"));
    bound.emplace_back(std::make_unique<Buffer>(v, nv, "v"));
    bound.emplace_back(std::make_unique<Buffer>(tau, nv, "tau"));
    bound.emplace_back(std::make_unique<Buffer>(u_sat, nv, "u_sat"));
    bound.emplace_back(std::make_unique<Buffer>(p, 3, "p"));
    bound.emplace_back(std::make_unique<Buffer>(saturated, 1, "saturated"));
    bound_.swap(bound);
    while (!pending_.empty()) {
      spare_.push_back(std::move(pending_.front().second));
      pending_.pop_front();
    }
    has_plan_ = false;
  }

  // The bound step with the plan an MpcSolution (read again only when another one is
  // given); whether every element of tau is finite.
  bool step(bp::object sol, double t) {
    if (bound_.empty()) throw std::logic_error("FeedbackCall.step before bind");
    use_plan(sol);
    return compute(t, given_);
  }

  // A plan for t >= t_apply_ns, copied now (as PlanHolder.publish in controller/components.py:
  // the first one acts at once, a later one is pending until its time).
  void publish(bp::object sol, std::int64_t t_apply_ns) {
    read_plan(sol, staging_);
    if (!has_plan_) {
      std::swap(plan_, staging_);
      has_plan_ = true;
      return;
    }
    Plan next;
    if (!spare_.empty()) {
      next = std::move(spare_.back());
      spare_.pop_back();
    }
    std::swap(next, staging_);
    pending_.emplace_back(t_apply_ns, std::move(next));
  }

  // The bound step at t with the plan published for t: 0, 1 when no plan was published,
  // 2 when tau is not finite.
  int tick(std::int64_t t_ns) override {
    if (bound_.empty()) throw std::logic_error("FeedbackCall.tick before bind");
    while (!pending_.empty() && pending_.front().first <= t_ns) {
      spare_.push_back(std::move(plan_));
      plan_ = std::move(pending_.front().second);
      pending_.pop_front();
    }
    if (!has_plan_) return 1;
    return compute(static_cast<double>(t_ns) * 1e-9, plan_) ? 0 : 2;
  }

  // ``command`` with the plan an MpcSolution, as ``step`` takes it (the published plans,
  // which ``tick`` uses, are another store: a call here leaves them alone).
  bool command_plan(bp::object sol, double t, In q, In v, Out tau, Out u_sat, Out p) {
    use_plan(sol);
    return command(t, given_, q, v, tau, u_sat, p);
  }

 private:
  struct Plan {
    RowMatrix xs, us;
    double t0 = 0.0, dt = 1.0;
  };

  bool compute(double t, const Plan& plan) {
    const auto tau = bound_[2]->map();
    const bool sat = command(t, plan, bound_[0]->map(), bound_[1]->map(), tau,
                             bound_[3]->map(), bound_[4]->map());
    *bound_[5]->data() = sat ? 1.0 : 0.0;
    return tau.allFinite();
  }

  // given_ read from an MpcSolution when it is another one than the last (no allocation
  // once the sizes are known; a plan refused leaves the last one in place).
  void use_plan(bp::object sol) {
    // None is given_obj_ before the first plan: refused, not read out of an empty plan
    if (sol.is_none()) throw std::invalid_argument("FeedbackCall: no plan (an MpcSolution is needed)");
    if (sol.ptr() == given_obj_.ptr()) return;
    read_plan(sol, given_staging_);
    std::swap(given_, given_staging_);
    given_obj_ = sol;  // held: its id stays its own while it is the plan
  }

  // An MpcSolution's arrays copied into out and checked; out is left unusable if it
  // throws (the callers read into a staging plan).
  void read_plan(bp::object sol, Plan& out) const {
    const bp::object xs = sol.attr("xs"), us = sol.attr("us");
    if (!copy_rows(xs.ptr(), out.xs)) out.xs = bp::extract<RowMatrix>(xs)();
    if (!copy_rows(us.ptr(), out.us)) out.us = bp::extract<RowMatrix>(us)();
    out.t0 = bp::extract<double>(sol.attr("t0"))();
    out.dt = bp::extract<double>(sol.attr("dt"))();
    if (out.us.rows() < 1 || out.xs.rows() != out.us.rows() + 1 || out.us.cols() != model_.nv ||
        out.xs.cols() != model_.nq + model_.nv || !(out.dt > 0.0))
      throw std::invalid_argument(
          "feedback: a plan needs xs (N+1, nq+nv), us (N, nv) and dt > 0");
  }

  // A C-contiguous 2-D float64 array copied into out; false (nothing read) where the
  // array is not one, for eigenpy's conversion to read it whatever its strides.
  static bool copy_rows(PyObject* array, RowMatrix& out) {
    Py_buffer view;
    if (PyObject_GetBuffer(array, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
      PyErr_Clear();
      return false;
    }
    const bool ok = view.ndim == 2 && view.format != nullptr && std::string(view.format) == "d";
    if (ok) {
      out.resize(view.shape[0], view.shape[1]);
      std::copy_n(static_cast<const double*>(view.buf), out.size(), out.data());
    }
    PyBuffer_Release(&view);
    return ok;
  }

  // tau = sat(u~) - g(q), sat(u~) and tool0's p written into the given arrays; whether u~
  // was saturated (a NaN counts as saturated).
  bool command(double t, const Plan& plan, In q, In v, Out tau, Out u_sat, Out p) {
    const RowMatrix &us_ = plan.us, &xs_ = plan.xs;
    const int n = static_cast<int>(us_.rows()), nq = model_.nq;
    const double s = std::max(0.0, (t - plan.t0) / plan.dt);
    if (hold_) {
      const int k = std::min(static_cast<int>(s + 1e-9), n - 1);
      u_ = us_.row(k).transpose();
      x_ = xs_.row(k + 1).transpose();
    } else {
      const int k = std::min(static_cast<int>(s), n - 1);
      const double f = std::min(s - k, 1.0);
      u_ = (us_.row(k) + f * (us_.row(std::min(k + 1, n - 1)) - us_.row(k))).transpose();
      x_ = (xs_.row(k + 1) + f * (xs_.row(std::min(k + 2, n)) - xs_.row(k + 1))).transpose();
    }
    const auto q_star = x_.head(nq);
    const auto v_star = x_.tail(model_.nv);
    pinocchio::computeFrameJacobian(model_, data_, q, fid_, pinocchio::LOCAL_WORLD_ALIGNED, J_);
    pinocchio::computeFrameJacobian(model_, data_star_, q_star, fid_,
                                    pinocchio::LOCAL_WORLD_ALIGNED, J_star_);
    const Vector3d p_meas = data_.oMf[fid_].translation();
    const Vector3d p_plan = data_star_.oMf[fid_].translation();
    const auto J = J_.topRows<3>();
    const Vector3d e_p = kp_c_.cwiseProduct(p_plan - p_meas);
    const Vector3d j_star_v_star = J_star_.topRows<3>() * v_star;
    const Vector3d j_v = J * v;
    const Vector3d e_d = kd_c_.cwiseProduct(j_star_v_star - j_v);
    u_tilde_ = u_ + kd_ * (v_star - v);
    u_tilde_ += kp_ * (q_star - q);
    u_tilde_ += J.transpose() * e_p;
    u_tilde_ += J.transpose() * e_d;
    bool saturated = false;
    for (int i = 0; i < u_tilde_.size(); ++i) {
      const double x = u_tilde_[i], hi = tau_max_[i];
      // as np.clip: a NaN stays NaN
      const double y = x < -hi ? -hi : (x > hi ? hi : x);
      u_sat[i] = y;
      saturated = saturated || !(y == x);
    }
    const VectorXd& g = pinocchio::computeGeneralizedGravity(model_, data_, q);
    tau = u_sat - g;
    p = p_meas;
    return saturated;
  }

  bp::object model_obj_;  // keeps the Python model (and so model_) alive
  const pinocchio::Model& model_;
  pinocchio::Data data_, data_star_;
  pinocchio::FrameIndex fid_;
  double kp_, kd_;
  Vector3d kp_c_, kd_c_;
  VectorXd tau_max_;
  bool hold_;
  Matrix6x J_, J_star_;
  Plan plan_, staging_;  // the published plan in use (tick's); the one being read
  bool has_plan_ = false;
  Plan given_, given_staging_;  // the plan of step and command, read by use_plan
  bp::object given_obj_;  // the MpcSolution given_ was read from, or None
  std::deque<std::pair<std::int64_t, Plan>> pending_;  // published, for later
  std::vector<Plan> spare_;  // plans used up, their memory kept for the next ones
  std::vector<std::unique_ptr<Buffer>> bound_;
  VectorXd u_, x_, u_tilde_;
};

}  // namespace

void twin_cosim::expose_feedback_law() {
  bp::class_<FeedbackCall, bp::bases<twin_cosim::Kernel>, boost::noncopyable>(
      "FeedbackCall",
      bp::init<bp::object, std::size_t, double, double, Vector3d, Vector3d, VectorXd, bool>(
          bp::args("self", "model", "tool_id", "Kp", "Kd", "Kp_c", "Kd_c", "tau_max", "hold")))
      // step and command take their plan through use_plan (a cache of which one is in);
      // tick, the published ones
      .def("command", &FeedbackCall::command_plan,
           bp::args("self", "sol", "t", "q", "v", "tau", "u_sat", "p"))
      .def("bind", &FeedbackCall::bind,
           bp::args("self", "q", "v", "tau", "u_sat", "p", "saturated"))
      .def("step", &FeedbackCall::step, bp::args("self", "sol", "t"))
      .def("publish", &FeedbackCall::publish, bp::args("self", "sol", "t_apply_ns"));
}
