// The master's tick in one call: the kernels of consecutive parts, run in their order,
// each one's time added to its own slot (twin/master.py keeps the per-part times).
#include <boost/python.hpp>

#include <chrono>
#include <memory>
#include <stdexcept>
#include <vector>

#include "native.hpp"

namespace bp = boost::python;
using twin_cosim::Buffer;
using twin_cosim::Kernel;

namespace {

class KernelChain {
 public:
  // kernels: objects deriving from Kernel; spent: a float64 array, a slot per kernel,
  // into which each tick's wall time [s] is added.
  KernelChain(bp::list kernels, bp::object spent) {
    const Py_ssize_t n = bp::len(kernels);
    if (n == 0) throw std::invalid_argument("KernelChain: at least one kernel is needed");
    for (Py_ssize_t i = 0; i < n; ++i) {
      bp::object k = kernels[i];
      bp::extract<Kernel&> kernel(k);
      if (!kernel.check()) throw std::invalid_argument("KernelChain: part " + std::to_string(i) + " is not a kernel");
      held_.push_back(k);
      kernels_.push_back(&kernel());
    }
    spent_ = std::make_unique<Buffer>(spent, n, "spent");
  }

  // Ticks kernels [start, n) at t; the index of the first that returned a code (then in
  // ``code``), or -1 when all returned 0. ``index``: the kernel that ran last (the one
  // that raised, if one did).
  int run(std::int64_t t_ns, int start) {
    using clock = std::chrono::steady_clock;
    const int n = static_cast<int>(kernels_.size());
    if (start < 0 || start > n) throw std::out_of_range("KernelChain.run: start outside the chain");
    double* spent = spent_->data();
    auto t0 = clock::now();
    for (int i = start; i < n; ++i) {
      index_ = i;
      const int code = kernels_[i]->tick(t_ns);
      const auto t1 = clock::now();
      spent[i] += std::chrono::duration<double>(t1 - t0).count();
      t0 = t1;
      if (code != 0) {
        code_ = code;
        return i;
      }
    }
    return -1;
  }

  int code() const { return code_; }
  int index() const { return index_; }

 private:
  std::vector<bp::object> held_;  // keeps each kernel alive
  std::vector<Kernel*> kernels_;
  std::unique_ptr<Buffer> spent_;
  int code_ = 0, index_ = -1;
};

bp::object self_of(bp::object self) { return self; }

}  // namespace

void twin_cosim::expose_kernels() {
  bp::class_<Kernel, boost::noncopyable>("Kernel", bp::no_init)
      .def("tick", &Kernel::tick, bp::args("self", "t_ns"))
      // what the master chains (twin/master.py reads a part's ``kernel``)
      .add_property("kernel", &self_of);
  bp::class_<KernelChain, boost::noncopyable>(
      "KernelChain", bp::init<bp::list, bp::object>(bp::args("self", "kernels", "spent")))
      .def("run", &KernelChain::run, bp::args("self", "t_ns", "start"))
      .add_property("code", &KernelChain::code)
      .add_property("index", &KernelChain::index);
}
