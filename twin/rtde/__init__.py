"""The twin behind the robot's RTDE interface: UR's RTDE protocol version 2, server side
(``protocol``, ``fields``, ``server``), the dashboard server and script port
(``ports``) and an emulation of ur_rtde's control script (``control``), so that
ur_rtde's RTDEReceiveInterface and RTDEControlInterface connect unchanged;
``twin.serve`` runs them with a plant."""
