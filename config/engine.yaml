# hvts_ros parameters for the default 4-cylinder, 16-valve engine.
# Sections are `/**/<node name>:` so that they reach the node in any namespace: every
# plant (/<valve_id>/plant_node, alone, in a plant_container or in process) reads
# `/**/plant_node:`; a section for one valve is `/cyl1_intake1/plant_node:`.
# Precedence (rcl): for one node, a later section or a later --params-file wins;
# `-p NAME:=VALUE` on the command line loses to any file section that names the node.
# Valve parameters (SI units) may be set for all plants under /**/plant_node.
/**:
  ros__parameters:
    use_sim_time: true             # every node on engine time: crank_node, the time source, forces it off
    # the cylinders' pressure on the valve heads, for the plants and the ECU's feed-forward alike
    gas_load: none                 # none | wiebe | motored | trace: cylinder pressure on the valve head
    cylinder:                      # the cylinder and its valve heads (model/cylinder.py), e.g.
      compression_ratio: 10.5      # [1] geometric compression ratio
      heat_release: 700.0          # [J] heat released into the gas per cycle

/**/crank_node:
  ros__parameters:
    engine_speed_rpm: 3000.0       # [rpm] engine speed set point
    speed_ramp_rpm_per_s: 2000.0   # [rpm/s] speed ramp rate toward a new set point
    mode: lockstep                 # lockstep | realtime: how the clock is paced
    real_time_factor: 1.0          # [1] sim seconds per wall second
    tick_period: 0.005             # [s] sim time between clock ticks

/**/ecu_node:
  ros__parameters:
    cylinders: 4                   # the engine's cylinders
    # timing map over engine speed, interpolated; angles [deg CA] of each cylinder's own
    # cycle (0 = TDC of its gas exchange), measured at the timing lift threshold
    timing_map_rpm: [1000.0, 3000.0, 5000.0, 7000.0]    # [rpm] engine speeds of the timing map
    intake_open_deg: [10.0, 10.0, 9.0, 8.0]             # [deg] crank angle of the intake opening at each timing_map_rpm
    intake_close_deg: [215.0, 230.0, 240.0, 250.0]      # [deg] crank angle of the intake closing at each timing_map_rpm
    exhaust_open_deg: [500.0, 490.0, 480.0, 470.0]      # [deg] crank angle of the exhaust opening at each timing_map_rpm
    exhaust_close_deg: [710.0, 710.0, 711.0, 712.0]     # [deg] crank angle of the exhaust closing at each timing_map_rpm
    # partial lift through the HOLD command: peak lift aimed at per map speed [m];
    # 0 = full lift (no HOLD); otherwise every entry in [0.0015, 0.03] m
    intake_lift: [0.0, 0.0, 0.0, 0.0]                   # [m] peak intake lift aimed at, at each timing_map_rpm
    exhaust_lift: [0.0, 0.0, 0.0, 0.0]                  # [m] peak exhaust lift aimed at, at each timing_map_rpm
    supply_pressure_min: 12.0e6    # [Pa] supply pressure below which supply_pressure_low is raised
    closed_loop: true              # correct the delays from the valve events
    lead_time: 0.025               # [s] commands are sent this far ahead
    revise_threshold_deg: 0.05     # [deg] a command sent and not yet due is sent again
    rail_ids: [rail]               # supply rails whose RailState on <rail_id>/state gives the feed-forward the rail pressure

/**/plant_node:
  ros__parameters:
    supply_pressure: 15.0e6        # [Pa] regulated supply pressure set point p_s
    piston_diameter: 0.010         # [m] actuator piston diameter D
    sample_decimation: 10          # publish every n-th RK4 step
    publish_period: 0.05           # [s] sim time between state batches

/**/plant_container:
  ros__parameters:
    # with rail_id set (hvts bench --rail engine does), one supply rail feeds the container's valves
    rail:                          # the rail (model/params.py RailParams), e.g.
      pump_flow: 1.5e-3            # [m^3/s] largest pump delivery Q_max
      pump_pressure: 15.0e6        # [Pa] compensator setting
      accumulator_volume: 0.5e-3   # [m^3] gas volume of the bladder accumulator at its precharge

/**/joint_state_node:
  ros__parameters:
    max_lag: 0.5                   # [s] sim time a tick waits for a silent valve before it is published with NaN for that valve

/**/recorder_node:
  ros__parameters:
    log_time: sim                  # sim | system: clock of the bag's log times
    compression: zstd_fast         # zstd_fast | zstd | none: MCAP chunk compression
