# Progress report of the plants of one process (a plant_node, a plant_container, the harness's
# plants), used by crank_node in lockstep mode and by the bench to count samples and deadlines:
# one message per clock tick acted on for every plant of the process that reports then, and one
# after a command heard in lockstep. Entry i of every array is the valve valve_id[i]'s.

std_msgs/Header header         # stamp: sim time of the crank state the report answers
string[] valve_id              # valves, e.g. "cyl1_intake1"
float64[] sim_time             # time up to which the plant has integrated [s]
uint64[] samples_published     # state samples published so far [1]
uint64[] batches_published     # ValveState messages published so far [1]
uint64[] events_published      # ValveEvent messages published so far [1]
uint64[] commands_applied      # solenoid commands applied so far [1]
uint64[] missed_deadlines      # commands that arrived after their execution time [1]
uint64[] rejected_commands     # commands rejected as invalid (NaN time, wrong valve, out of order) [1]
uint64[] commands_received     # solenoid commands for this valve that reached the plant, whatever
                               # their verdict (applied, rejected, refused by the rate limit) [1]
uint64[] lost_commands         # commands that never arrived: gaps in the sequence of the command
                               # stream followed (one ecu_epoch) [1]
uint64[] ecu_epoch             # newest command stream heard for this valve (0: none yet) [ns]
uint64[] last_sequence         # highest sequence heard in that stream: the lockstep crank compares
                               # it with the ECU's commands_sent [1]
uint8[] level                  # diagnostic_msgs/DiagnosticStatus level: 0 OK, 1 WARN, 2 ERROR [1]
string[] message               # human-readable health summary
