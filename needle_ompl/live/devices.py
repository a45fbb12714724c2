"""What travels on the live link: device names, message types, frames and units.

Units: mm for every length and position (TRANSFORM translations, POINT and POLYDATA
coordinates), rad for angles, 1/mm for curvature, mN for forces; time stamps in seconds since
1970 (uint32 s + uint32 2^-32 s fraction; 0 = none given). Values travel as float32 (a step of
7.6e-6 mm at 100 mm), so a consumer that must equal the simulator reads the float32 values.
Frames are named ``XToY`` as in PLUS (the transform maps coordinates in frame X to frame Y);
scene coordinates are Slicer's RAS.

Into the project (``--tracker``):

* TRANSFORM ``NeedleTipToReference`` (``--tip-device``): the tip frame in the tracker's
  reference frame; rotation columns are the tip's x (bevel / bend reference), y, and z axes, z
  the needle's direction of insertion (the frame of ``geometry``); the registration
  (ReferenceToRAS) takes it to the scene.
* POINT or TRANSFORM ``TargetToRAS`` (``--target-device``, optional): a moving target, RAS mm
  (the first point of a POINT message, or a TRANSFORM's translation); the loop corrects toward
  it locally at its next replans.

* STRING ``NeedleState`` (from the robot, ``--robot``): JSON (the last command's sequence
  number, the insertion depth in mm, ``reached`` / ``moving`` / ``holding``), sent when a command
  is reached, on a hold, and when a connection opens (:mod:`.payloads`).

Out of the project (``--robot``; the tracker's connection when they are one), each control step:

* STRING ``NeedleCommand``: JSON (sequence number, absolute insertion depth to reach in mm,
  absolute bevel angle in rad, commanded curvature in 1/mm, ``hold``).
* POLYDATA ``PlannedPath``: the remaining plan's centreline in RAS mm, one line cell through all
  points, a point scalar ``Depth`` (insertion depth in mm at each point); Slicer shows a model.
* TRANSFORM ``PredictedTipToRAS``: the controller's estimate of the tip frame, RAS mm.
* STRING ``NeedleStatus``: JSON (depth, estimated target error, predicted peak f_perp,
  P(damage), state running / hold / done / aborted, reason).

Messages are sent with header version 1 (the reference library 1.11 and PLUS read it); version
2 messages (Slicer's, with metadata) are read. A client answering GET_POLYDATA (the reference
PolyDataClient) gets the latest ``PlannedPath``.
"""

from __future__ import annotations

TIP = "NeedleTipToReference"
TARGET = "TargetToRAS"
COMMAND = "NeedleCommand"
PLANNED_PATH = "PlannedPath"
PREDICTED_TIP = "PredictedTipToRAS"
STATUS = "NeedleStatus"
ROBOT_STATE = "NeedleState"
