# Progress report of the project's ECU for the lockstep crank (crank_node), on ecu_progress:
# sent when the ECU has acted on a crank state, and again whenever it takes valve events in (at a
# plant status, which follows the events its process published).
# The crank advances only once every plant has heard every command sent to it (PlantStatus
# ecu_epoch, last_sequence: a plant that joins a running engine, those sent after its first
# report; one that joins at the run's t = 0, those after commands_before_run) and the ECU has
# every event the plants published (PlantStatus events_published), so that a lockstep run is
# deterministic by construction.
# An ECU of your own may report rosgraph_msgs/Clock on ecu_reached instead (stamp only).

std_msgs/Header header     # stamp: sim time of the last crank state the ECU acted on
uint64 ecu_epoch           # the ECU's command stream (SolenoidCommand ecu_epoch) [ns]
string[] valve_ids         # the ECU's valves, e.g. "cyl1_intake1"
uint64[] commands_sent     # per valve: sequence of the last command sent in this epoch (the
                           # number of commands sent to it) [1]
uint64[] events_received   # per valve: ValveEvents the ECU has taken in [1]
uint64[] commands_before_run  # per valve: commands sent before the current run (the first crank
                              # state the ECU heard, or one that took the clock back): a plant that
                              # joins at t = 0 of the run hears every later one [1]; empty: unknown
