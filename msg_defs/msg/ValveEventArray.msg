# The valve events of the plants of one process (a plant_node, a plant_container, the harness's
# plants) from one crank state's integration, on <engine>/valve_events: one message per process
# and crank state with events instead of one per event. Each event names its valve (valve_id)
# and keeps its own header (stamp: its seating time) and the commands it answers (ecu_epoch,
# open_sequence, ...), so a bag and an ECU of your own still see every valve's events one by one.
# A writer sends at most 256 events in one array (schema.MAX_EVENTS_PER_ARRAY; more go in the
# next array of the same crank state); the ECU and the bench refuse a longer array whole (logged).

std_msgs/Header header       # stamp: sim time of the crank state the plants integrated to [s]
ValveEvent[] events          # the events, in the order the plants gave them (each valve's in
                             # the order of its actuations)
