# Haptic role (drivers/haptic, docs/haptic.md). All pure and seeded: no hardware, no wall
# clock; the e-stop test opens a USB device that this machine does not have.
nf_add_gtest(test_haptic_estop SOURCES test_haptic_estop.cpp LIBS nf_haptic)
nf_add_gtest(test_haptic_plant SOURCES test_haptic_plant.cpp LIBS nf_haptic)
