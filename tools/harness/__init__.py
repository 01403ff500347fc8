"""What runs a rig and a master together: the closed loops (serial and CAN, virtual
and real time), the simulated vision and IR sources, the rig as a child process, and
the scenario-to-MasterConfig builder.  Above master, firmware_emu and sim."""
