"""The twin behind the robot's RTDE interface: UR's RTDE protocol version 2, server side
(``protocol``, ``fields``, ``server``); ``twin.serve`` runs it with a plant."""
