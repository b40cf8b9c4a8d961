# Nominal simulation scenario (excavator_control.scenario): the plant is the identified model of
# Tables 2-3 (no mismatch) with realistic sensors and a modest soil load during cutting.
# Floats are written with a dot and a signed exponent (2.0e+7): PyYAML reads 2.0e7 as a string.
seed: 1
supply_pressure_pa: 2.0e+7            # the plant's true Ps [Pa] (= the controller's)
plant_scale: {boom: {}, arm: {}, bucket: {}}   # factors on the plant's a1..a7: none
noise:
  stroke_m: 1.0e-4                    # wire displacement sensor, 1 sigma [m]
  pressure_pa: 5.0e+4                 # each chamber pressure sensor, 1 sigma [Pa]
delay_ticks: 0
soil:
  ground_z_m: -0.1                    # tip below this height (machine frame) [m] meets soil
  pressure_pa: {boom: 0.0, arm: 8.0e+5, bucket: 5.0e+5}   # Coulomb-type resistance, as load pressure
quantization:                         # CAN signal resolution
  stroke_m: 1.0e-5
  pressure_pa: 1.0e+3
