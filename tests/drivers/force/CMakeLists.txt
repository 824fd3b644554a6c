# Force/torque sensor drivers (drivers/force). Peers are real and local: a UDP RDT
# simulator on 127.0.0.1, libmodbus servers (TCP on 127.0.0.1, RTU on a pty), the Debian
# pymodbus server, pty pairs for serial stream mode, candump -L logs written by the tests.
nf_add_gtest(test_force_netft SOURCES test_force_netft.cpp LIBS nf_force nf_force_peers)
nf_add_gtest(test_force_ati_can SOURCES test_force_ati_can.cpp LIBS nf_force)
nf_add_gtest(test_force_robotiq SOURCES test_force_robotiq.cpp LIBS nf_force)
nf_add_gtest(test_force_sim SOURCES test_force_sim.cpp LIBS nf_force)

# Replay of recorded sessions goes through the session reader (session/).
nf_add_gtest(test_force_replay_session SOURCES test_force_replay_session.cpp LIBS nf_force nf_session)
