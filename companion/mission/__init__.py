"""The search mission as an explicit state machine, one step per control tick.

    CONNECT → WAIT_HEALTHY (GPS fix, EKF on GPS, home, ARVA receiver heard) → SET_GUIDED → ARM
      → TAKEOFF → TRANSIT → SEARCH
    TRANSIT / SEARCH / REJOIN ──(a signal ≤ 35 m, or a tracked one being passed by)──▶ APPROACH
    APPROACH: flux following (eq. 8-10); flown by the dipole fit where the flux cannot lead
      ──(≤ 2.5 m, or closest at the terrain offset)──▶ FINE_SEARCH → MARK → REJOIN → SEARCH
    all expected found → RETURN → LAND → DONE
    pattern flown (it ends at home) → coverage of the reported track → HOLES (a pass through
      each hole, battery allowing) → RETURN → LAND → DONE: AREA_COVERED if no hole is left,
      else INCOMPLETE
    in flight, the vehicle unheard for 2 s → hold (brake), then on from where it is heard
      again (a search rejoins the pattern); 30 s unheard → LINK_LOST, RTL asked, ABORTED_LINK
    in flight, a departure the Supervisor names (disarmed, landed, mode changed, off the
      setpoints, too low, the receiver silent or on a foreign clock) → its safe action
      (RTL, or LAND on the ground) → ABORTED, waiting for the vehicle to disarm → DONE;
      interrupt() (SIGINT, SIGTERM) the same with outcome INTERRUPTED

Every motion is a Ruckig motion from the last commanded state (``SetpointGenerator``), so no
transition jumps. The mission knows only the search configuration and what arrives over
MAVLink; it reads no ground truth and imports nothing of the simulator. Time is the vehicle's.
"""

from companion.mission.machine import Mission
from companion.mission.model import NEAR_FLOOR_M, Phase
from companion.outcome import Fault, Outcome

__all__ = ["NEAR_FLOOR_M", "Fault", "Mission", "Outcome", "Phase"]
