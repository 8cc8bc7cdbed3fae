// The compiled path's module (_native): each file exposes its classes to Python.
#pragma once

#include <boost/python.hpp>
#include <Eigen/Core>

#include <cstdint>
#include <stdexcept>
#include <string>

namespace twin_cosim {
// Plans and paths as numpy holds them: a row per node or vertex.
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// A float64 numpy array's memory, held for the life of the binding and read or written in
// place: a C-contiguous array of n doubles (n < 0: any number but none), writable unless
// it is only read.
class Buffer {
 public:
  Buffer(boost::python::object array, Py_ssize_t n, const std::string& name,
         bool writable = true)
      : array_(array) {
    const int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(array.ptr(), &view_, flags) != 0) {
      boost::python::throw_error_already_set();
    }
    const std::string format = view_.format == nullptr ? "B" : view_.format;
    const Py_ssize_t len = view_.len / static_cast<Py_ssize_t>(sizeof(double));
    if (format != "d" || (n >= 0 && len != n) || (n < 0 && len == 0)) {
      PyBuffer_Release(&view_);
      throw std::invalid_argument(name + ": a contiguous float64 array of " +
                                  (n >= 0 ? std::to_string(n) : "at least 1") + " is needed");
    }
  }
  ~Buffer() { PyBuffer_Release(&view_); }
  Buffer(const Buffer&) = delete;
  Buffer& operator=(const Buffer&) = delete;
  double* data() const { return static_cast<double*>(view_.buf); }
  Eigen::Index size() const { return static_cast<Eigen::Index>(view_.len / sizeof(double)); }
  Eigen::Map<Eigen::VectorXd> map() const { return {data(), size()}; }

 private:
  boost::python::object array_;
  Py_buffer view_{};
};

// One part of the loop's tick that runs without Python (the feedback law, the recorder's
// row, the monitor's check, the delay and noise blocks): ``tick`` does a tick's work at t
// and returns 0, or a code that its Python owner acts on (a full chunk to write out, the
// next noise draws to take, a StopSimulation to raise).
// A KernelChain runs several in one call from the master.
class Kernel {
 public:
  virtual ~Kernel() = default;
  virtual int tick(std::int64_t t_ns) = 0;
};

void expose_kernels();  // first: the others derive from Kernel
void expose_mpc_call();
void expose_feedback_law();
void expose_kinematics();
void expose_observers();
void expose_blocks();
}  // namespace twin_cosim
