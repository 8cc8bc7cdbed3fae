"""Plants: the robot as a co-simulation component. Every plant has the same ports:

inputs  ``tau``          commanded joint torque [N m], gravity excluded (UR direct torque)
outputs ``q``, ``v``     joint positions [rad] and velocities [rad/s]
        ``tau_applied``  total joint torque acting on the arm [N m] (command + g(q))
"""
