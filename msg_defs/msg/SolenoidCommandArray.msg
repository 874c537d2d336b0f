# The solenoid commands of one cylinder's valves that its ECU issues together (at one crank
# state), on <engine>/cyl<N>/solenoid_commands (schema.command_topic): one message per cylinder
# and crank state instead of one per valve. Each command names its valve (valve_id) and keeps
# that valve's own stream (ecu_epoch, sequence), so a bag and an ECU of your own still see and
# send every valve's commands one by one. Each plant of the cylinder takes the commands for its
# own valve, in their order in the array, and leaves its cylinder's other valves' to their
# plants; a command that names a valve of another cylinder is refused (unknown_valve) by every
# plant of this one that hears it (one that names a valve of this cylinder the engine does not
# have, e.g. cyl1_intake2 with one intake valve a cylinder, reaches no plant). A plant refuses an
# array of more than 64 commands whole (schema.MAX_COMMANDS_PER_ARRAY; logged at WARN).

std_msgs/Header header       # stamp: sim time at which the ECU issued the commands
SolenoidCommand[] commands   # the commands, each for one valve of this cylinder (its own
                             # header.stamp the same issue time)
