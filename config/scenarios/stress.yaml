# Stress scenario (excavator_control.scenario): the plant departs from the controller's model by
# >= 15 % on several a_i, its supply pressure is 10 % below the configured 20 MPa, the soil load is
# heavy, sensors are noisier and every measurement arrives one sample (10 ms) late.
# Still physically feasible: the bucket, friction-bound (a4/a3 = 7.6 MPa of its 12 MPa), needs
# ~11 MPa to cut at the trajectory's peak 0.036 m/s through 1 MPa of soil with these factors.
# Floats are written with a dot and a signed exponent (2.0e+7): PyYAML reads 2.0e7 as a string.
seed: 7
supply_pressure_pa: 1.8e+7            # the plant's true Ps [Pa]: 10 % below the controller's
plant_scale:                          # factors on the plant's a1..a7
  boom:   {a2: 1.2, a4: 1.3, a7: 0.85}
  arm:    {a3: 0.85, a6: 1.2, a7: 0.8}
  bucket: {a2: 0.85, a6: 1.15, a7: 1.2}
noise:
  stroke_m: 2.0e-4
  pressure_pa: 1.0e+5
delay_ticks: 1
soil:
  ground_z_m: -0.1
  pressure_pa: {boom: 0.0, arm: 1.5e+6, bucket: 1.0e+6}
quantization:
  stroke_m: 1.0e-5
  pressure_pa: 1.0e+3
