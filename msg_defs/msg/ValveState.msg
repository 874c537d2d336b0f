# A batch of consecutive integration samples of one valve plant.
# Samples are equally spaced in sim time (sample_period); first_sample is the
# running index of time[0], so a gap between batches shows a lost message.

std_msgs/Header header     # stamp: sim time of the last sample in the batch
string valve_id            # valve, e.g. "cyl1_intake1"
uint64 first_sample        # running index of the first sample of this batch [1]
float64 sample_period      # time between samples [s]
float64[] time             # sample times [s]
float64[] lift             # valve lift y, 0 = on the seat, positive = open [m]
float64[] velocity         # valve velocity dy/dt [m/s]
float64[] spool_position   # distributor spool position x, + = P->A open [m]
float64[] p_a              # absolute pressure in chamber A (opening side) [Pa]
float64[] p_b              # absolute pressure in chamber B (closing, rod side) [Pa]
float64[] p_supply         # absolute supply pressure at the distributor [Pa]
float64[] supply_energy    # hydraulic energy drawn from the supply since start, integral of p_s*Q_s dt [J]
