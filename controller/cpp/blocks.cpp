// twin/blocks.py's delay and noise as kernels (its docstring defines both): the same
// values, so that a chain of the loop's kernels need not stop for them.
#include <boost/python.hpp>

#include <algorithm>
#include <memory>
#include <stdexcept>
#include <vector>

#include "native.hpp"

namespace bp = boost::python;
using twin_cosim::Buffer;

namespace {

// y = u as it was `steps` ticks ago (zero before), through a ring of `steps` rows.
class DelayLine : public twin_cosim::Kernel {
 public:
  DelayLine(bp::object u, bp::object y, int steps)
      : u_(u, -1, "u", false), y_(y, u_.size(), "y"), steps_(steps) {
    if (steps < 0) throw std::invalid_argument("DelayLine: steps must be 0 or more");
    ring_.assign(static_cast<std::size_t>(std::max(1, steps)) * u_.size(), 0.0);
  }

  int tick(std::int64_t) override {
    const Eigen::Index n = u_.size();
    const double* u = u_.data();
    double* y = y_.data();
    if (steps_ == 0) {
      std::copy_n(u, n, y);
      return 0;
    }
    double* slot = ring_.data() + (k_ % steps_) * n;
    std::copy_n(slot, n, y);
    std::copy_n(u, n, slot);
    ++k_;
    return 0;
  }

 private:
  Buffer u_, y_;
  int steps_;
  long long k_ = 0;
  std::vector<double> ring_;
};

// q_out = q_in + q_std * row[:n], v_out = v_in + v_std * row[n:], the rows of a chunk of
// standard normal draws (rows, 2n) taken in turn; tick says 1, and does nothing, when
// the chunk is used up (its owner draws the next one into it and calls ``rewind``).
class NoiseAdder : public twin_cosim::Kernel {
 public:
  NoiseAdder(bp::object q_in, bp::object v_in, bp::object q_out, bp::object v_out,
             double q_std, double v_std, bp::object draws, Py_ssize_t rows)
      : q_in_(q_in, -1, "q_in", false),
        v_in_(v_in, q_in_.size(), "v_in", false),
        q_out_(q_out, q_in_.size(), "q_out"),
        v_out_(v_out, q_in_.size(), "v_out"),
        draws_(draws, rows * 2 * q_in_.size(), "draws", false),
        q_std_(q_std),
        v_std_(v_std),
        rows_(rows),
        row_(rows) {}

  int tick(std::int64_t) override {
    if (row_ >= rows_) return 1;
    const Eigen::Index n = q_in_.size();
    const double* z = draws_.data() + row_ * 2 * n;
    const double *qi = q_in_.data(), *vi = v_in_.data();
    double *qo = q_out_.data(), *vo = v_out_.data();
    for (Eigen::Index i = 0; i < n; ++i) qo[i] = qi[i] + q_std_ * z[i];
    for (Eigen::Index i = 0; i < n; ++i) vo[i] = vi[i] + v_std_ * z[n + i];
    ++row_;
    return 0;
  }

  void rewind() { row_ = 0; }

 private:
  Buffer q_in_, v_in_, q_out_, v_out_, draws_;
  double q_std_, v_std_;
  Py_ssize_t rows_, row_;
};

}  // namespace

void twin_cosim::expose_blocks() {
  bp::class_<DelayLine, bp::bases<twin_cosim::Kernel>, boost::noncopyable>(
      "DelayLine", bp::init<bp::object, bp::object, int>(bp::args("self", "u", "y", "steps")));
  bp::class_<NoiseAdder, bp::bases<twin_cosim::Kernel>, boost::noncopyable>(
      "NoiseAdder",
      bp::init<bp::object, bp::object, bp::object, bp::object, double, double, bp::object,
               Py_ssize_t>(bp::args("self", "q_in", "v_in", "q_out", "v_out", "q_std", "v_std",
                                    "draws", "rows")))
      .def("rewind", &NoiseAdder::rewind);
}
