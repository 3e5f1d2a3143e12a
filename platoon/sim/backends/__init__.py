"""The two ways to run a world: agent cores in this process, or one agent process per car
over Zenoh and the simulator's CAN transport; one lockstep driver for both."""
