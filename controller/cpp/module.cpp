// twin_cosim.controller._native: the MPC's per-call work, the 500 Hz feedback law, the
// loop's per-sample recording, checks and blocks, the chain that runs them, and the
// recorded tool's placements, compiled;
// controller/mpc.py, controller/feedback.py, controller/metrics.py, twin/observers.py and
// twin/blocks.py keep the Python reference.
#include <boost/python.hpp>
#include <eigenpy/eigenpy.hpp>

#include "native.hpp"

BOOST_PYTHON_MODULE(_native) {
  eigenpy::enableEigenPy();
  eigenpy::enableEigenPySpecific<twin_cosim::RowMatrix>();
  twin_cosim::expose_kernels();
  twin_cosim::expose_mpc_call();
  twin_cosim::expose_feedback_law();
  twin_cosim::expose_kinematics();
  twin_cosim::expose_observers();
  twin_cosim::expose_blocks();
}
