// The per-sample work of twin/observers.py's recorder and divergence monitor over
// arrays bound once, as kernels the master runs without Python.
#include <boost/python.hpp>

#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "native.hpp"

namespace bp = boost::python;
using twin_cosim::Buffer;

namespace {

// The recorder's rows: at each tick, t and each signal into the next row of a
// (rows, 1 + sum of the signals' sizes) float64 chunk; tick says 1 when the chunk is full.
class RowGather : public twin_cosim::Kernel {
 public:
  RowGather(bp::list signals, bp::object chunk, Py_ssize_t rows) {
    Py_ssize_t width = 1;
    for (Py_ssize_t i = 0; i < bp::len(signals); ++i) {
      signals_.emplace_back(std::make_unique<Buffer>(signals[i], -1, "signal " + std::to_string(i), false));
      width += signals_.back()->size();
    }
    if (rows < 1) throw std::invalid_argument("RowGather: a chunk of at least one row is needed");
    chunk_ = std::make_unique<Buffer>(chunk, rows * width, "chunk");
    rows_ = rows;
    width_ = width;
  }

  int tick(std::int64_t t_ns) override {
    if (n_ >= rows_) throw std::out_of_range("RowGather.tick: the chunk is full (clear it)");
    double* row = chunk_->data() + n_ * width_;
    *row++ = static_cast<double>(t_ns) * 1e-9;
    for (const auto& s : signals_) {
      const double* src = s->data();
      for (Eigen::Index i = 0; i < s->size(); ++i) *row++ = src[i];
    }
    return ++n_ == rows_ ? 1 : 0;
  }

  Py_ssize_t rows() const { return n_; }
  void clear() { n_ = 0; }

 private:
  std::vector<std::unique_ptr<Buffer>> signals_;
  std::unique_ptr<Buffer> chunk_;
  Py_ssize_t rows_ = 0, width_ = 0, n_ = 0;
};

// Whether q and v are finite, lo <= q <= hi and |v| <= v_hi (v_hi: None for no bound).
class StateBounds {
 public:
  StateBounds(bp::object q, bp::object v, bp::object lo, bp::object hi, bp::object v_hi)
      : q_(q, -1, "q", false),
        v_(v, q_.size(), "v", false),
        lo_(lo, q_.size(), "lo", false),
        hi_(hi, q_.size(), "hi", false) {
    if (!v_hi.is_none()) v_hi_ = std::make_unique<Buffer>(v_hi, q_.size(), "v_hi", false);
  }

  bool within() const {
    const double *q = q_.data(), *v = v_.data(), *lo = lo_.data(), *hi = hi_.data();
    const double* v_hi = v_hi_ ? v_hi_->data() : nullptr;
    for (Eigen::Index i = 0; i < q_.size(); ++i) {
      if (!(std::isfinite(q[i]) && std::isfinite(v[i]) && lo[i] <= q[i] && q[i] <= hi[i]))
        return false;
      if (v_hi != nullptr && !(std::fabs(v[i]) <= v_hi[i])) return false;
    }
    return true;
  }

 private:
  Buffer q_, v_, lo_, hi_;
  std::unique_ptr<Buffer> v_hi_;
};

// The divergence monitor's tick: 1 when the state fails StateBounds, 2 when saturated[0]
// (None: not judged) has been non-zero for max_samples ticks in a row, else 0.
class StateCheck : public twin_cosim::Kernel {
 public:
  StateCheck(bp::object q, bp::object v, bp::object lo, bp::object hi, bp::object v_hi,
             bp::object saturated, int max_samples)
      : bounds_(q, v, lo, hi, v_hi), max_samples_(max_samples) {
    if (!saturated.is_none()) saturated_ = std::make_unique<Buffer>(saturated, 1, "saturated", false);
    if (max_samples < 1) throw std::invalid_argument("StateCheck: max_samples must be at least 1");
  }

  int tick(std::int64_t) override {
    if (!bounds_.within()) return 1;
    if (saturated_) {
      run_ = *saturated_->data() != 0.0 ? run_ + 1 : 0;
      if (run_ >= max_samples_) return 2;
    }
    return 0;
  }

  int saturated_run() const { return run_; }

 private:
  StateBounds bounds_;
  std::unique_ptr<Buffer> saturated_;
  int max_samples_, run_ = 0;
};

}  // namespace

void twin_cosim::expose_observers() {
  bp::class_<RowGather, bp::bases<twin_cosim::Kernel>, boost::noncopyable>(
      "RowGather", bp::init<bp::list, bp::object, Py_ssize_t>(
                       bp::args("self", "signals", "chunk", "rows")))
      .add_property("rows", &RowGather::rows)
      .def("clear", &RowGather::clear);
  bp::class_<StateBounds, boost::noncopyable>(
      "StateBounds", bp::init<bp::object, bp::object, bp::object, bp::object, bp::object>(
                         bp::args("self", "q", "v", "lo", "hi", "v_hi")))
      .def("within", &StateBounds::within);
  bp::class_<StateCheck, bp::bases<twin_cosim::Kernel>, boost::noncopyable>(
      "StateCheck",
      bp::init<bp::object, bp::object, bp::object, bp::object, bp::object, bp::object, int>(
          bp::args("self", "q", "v", "lo", "hi", "v_hi", "saturated", "max_samples")))
      .add_property("saturated_run", &StateCheck::saturated_run);
}
