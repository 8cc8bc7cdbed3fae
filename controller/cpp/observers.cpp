// The per-sample work of twin/observers.py's recorder and divergence monitor over
// arrays bound once: one call a sample instead of a numpy call per signal.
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

// Row n of a (rows, 1 + sum of the signals' sizes) float64 chunk: t, then each signal.
class RowGather {
 public:
  RowGather(bp::list signals, bp::object chunk, Py_ssize_t rows) {
    Py_ssize_t width = 1;
    for (Py_ssize_t i = 0; i < bp::len(signals); ++i) {
      signals_.emplace_back(std::make_unique<Buffer>(signals[i], -1, "signal " + std::to_string(i), false));
      width += signals_.back()->size();
    }
    chunk_ = std::make_unique<Buffer>(chunk, rows * width, "chunk");
    rows_ = rows;
    width_ = width;
  }

  void write(Py_ssize_t n, double t) {
    if (n < 0 || n >= rows_) throw std::out_of_range("RowGather.write: row out of the chunk");
    double* row = chunk_->data() + n * width_;
    *row++ = t;
    for (const auto& s : signals_) {
      const double* src = s->data();
      for (Eigen::Index i = 0; i < s->size(); ++i) *row++ = src[i];
    }
  }

 private:
  std::vector<std::unique_ptr<Buffer>> signals_;
  std::unique_ptr<Buffer> chunk_;
  Py_ssize_t rows_ = 0, width_ = 0;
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

}  // namespace

void twin_cosim::expose_observers() {
  bp::class_<RowGather, boost::noncopyable>(
      "RowGather", bp::init<bp::list, bp::object, Py_ssize_t>(
                       bp::args("self", "signals", "chunk", "rows")))
      .def("write", &RowGather::write, bp::args("self", "n", "t"));
  bp::class_<StateBounds, boost::noncopyable>(
      "StateBounds", bp::init<bp::object, bp::object, bp::object, bp::object, bp::object>(
                         bp::args("self", "q", "v", "lo", "hi", "v_hi")))
      .def("within", &StateBounds::within);
}
