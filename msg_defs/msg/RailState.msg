# A batch of consecutive samples of one shared supply rail (pump, relief valve, accumulator
# and rail oil), published by the process that integrates the rail together with the valves
# it feeds (plant_container, or the harness in-process). Samples are equally spaced in sim
# time (sample_period); first_sample is the running index of time[0].

std_msgs/Header header     # stamp: sim time of the last sample in the batch
string rail_id             # rail, e.g. "rail"
string[] valve_ids         # valves the rail feeds, e.g. ["cyl1_intake1", ...]
uint64 first_sample        # running index of the first sample of this batch [1]
float64 sample_period      # time between samples [s]
float64[] time             # sample times [s]
float64[] rail_pressure    # absolute rail pressure p_r [Pa]
float64[] pump_flow        # pump delivery Q_pump [m^3/s]
float64[] relief_flow      # flow through the relief valve [m^3/s]
float64[] pump_energy      # hydraulic energy delivered by the pump since start, int p_r Q_pump dt [J]
float64[] relief_energy    # energy spilled by the relief valve since start, int p_r Q_relief dt [J]
