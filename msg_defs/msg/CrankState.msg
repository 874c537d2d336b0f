# State of the crank shaft, published by crank_node at every clock tick. It is the
# simulated truth and the plants' time base (they integrate up to header.stamp).
# The four-stroke cycle spans 720 deg of crank angle (4*pi rad); angle 0 is
# top dead centre (TDC) of cylinder 1 at the start of its intake stroke.

std_msgs/Header header     # stamp: sim time of this state; frame_id: unused
float64 angle              # crank angle within the cycle [rad], 0 <= angle < 4*pi
float64 speed              # crank angular speed [rad/s]
float64 speed_setpoint     # commanded engine speed the ramp is heading for [rad/s]
float64 acceleration       # angular acceleration at this state [rad/s^2], from the crank's speed
                           # model: the ramp toward speed_setpoint over the next tick
uint64 cycle               # number of completed 720 deg engine cycles [1]
float64 cycle_start_time   # sim time at which the current cycle began [s]
bool crank_signal          # [1] false while the crank sensor signal is lost (injected
                           # fault, crank_node parameter crank_signal): the ECU must not
                           # use this state; the plants and recorders still do
