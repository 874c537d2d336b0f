# One actuation of one valve (open, then seated again), reported by its plant
# when the valve has come back to its seat, in its process's ValveEventArray on
# valve_events (the events of one crank state in one message). Times are sim times; angles are
# crank angles within the 720 deg cycle, measured at the timing lift threshold.
# The commands it answers are named by (ecu_epoch, sequence) as SolenoidCommand
# carries them: an ECU correlates by those, never by the float times.

std_msgs/Header header         # stamp: sim time at which the valve seated
string valve_id                # valve, e.g. "cyl1_intake1"
uint64 cycle                   # engine cycle of the opening command [1]
uint64 ecu_epoch               # ecu_epoch of the commands it answers [ns] (0: none)
uint64 open_sequence           # sequence of the OPEN that began it (0: no such command) [1]
uint64 close_sequence          # sequence of the CLOSE that ended it (0: no such command) [1]
uint64 hold_sequence           # sequence of the HOLD that stopped it at partial lift (0: none) [1]
float64 open_command_time      # sim time at which the OPEN took effect [s] (its execution
                               # time, or its arrival if it came late)
float64 close_command_time     # sim time at which the CLOSE took effect [s]
float64 opening_time           # lift rose through the timing threshold [s]
float64 closing_time           # lift fell through the timing threshold [s]
float64 seating_time           # valve reached its seat [s]
float64 opening_angle          # crank angle at opening_time [rad]
float64 closing_angle          # crank angle at closing_time [rad]
float64 target_opening_angle   # opening angle the ECU aimed at [rad]
float64 target_closing_angle   # closing angle the ECU aimed at [rad]
float64 timing_threshold       # lift at which opening/closing are measured [m]
float64 target_lift            # peak lift the ECU aimed at (the full stroke unless partial lift) [m]
float64 peak_lift              # largest lift of this actuation [m]
float64 peak_velocity          # largest |velocity| of this actuation [m/s]
float64 seating_velocity       # |velocity| when the valve reached its seat [m/s]
float64 time_area              # integral of lift over time, seat to seat [m*s]
float64 supply_energy          # hydraulic energy drawn from the supply during the actuation [J]
float64 min_supply_pressure    # lowest supply pressure p_s seen since the previous event [Pa]
uint32 cavitation_count        # times a chamber pressure fell below cavitation_pressure in this
                               # actuation: where the paper's no-cavitation assumption fails [1]
