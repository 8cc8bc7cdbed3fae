// tool0's placement along a recorded run, one forward kinematics a row in C++: the
// derived columns (the tool's position and turn) of controller/metrics.py over a chunk.
#include <boost/python.hpp>
#include <eigenpy/eigenpy.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>

#include <stdexcept>

#include "native.hpp"

namespace bp = boost::python;
using twin_cosim::RowMatrix;

namespace {

// (positions (n, 3), rotations (n, 9) row-major) of frame ``frame`` at each row of q (n, nq).
bp::tuple frame_placements(const pinocchio::Model& model, pinocchio::FrameIndex frame,
                           const RowMatrix& q) {
  if (q.cols() != model.nq) throw std::invalid_argument("frame_placements: q must be (n, nq)");
  if (frame >= model.frames.size()) throw std::invalid_argument("frame_placements: no such frame");
  pinocchio::Data data(model);
  RowMatrix positions(q.rows(), 3), rotations(q.rows(), 9);
  for (Eigen::Index k = 0; k < q.rows(); ++k) {
    pinocchio::forwardKinematics(model, data, q.row(k).transpose());
    const pinocchio::SE3& m = pinocchio::updateFramePlacement(model, data, frame);
    positions.row(k) = m.translation().transpose();
    for (int i = 0; i < 3; ++i) rotations.row(k).segment<3>(3 * i) = m.rotation().row(i);
  }
  return bp::make_tuple(positions, rotations);
}

}  // namespace

void twin_cosim::expose_kinematics() {
  bp::def("frame_placements", &frame_placements, bp::args("model", "frame", "q"));
}
