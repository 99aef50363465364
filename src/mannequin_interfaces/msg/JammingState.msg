# State of the pneumatic layer-jamming system.
std_msgs/Header header
string[] bar_names           # jamming bar names, as in config/robot.yaml
float64[] pressure_pa        # measured gauge pressure per bar [Pa]; negative = vacuum
float64[] setpoint_pa        # commanded gauge pressure per bar [Pa], in [-80000, 0]
bool[] jammed                # true when pressure_pa is within tolerance of a setpoint below the jam threshold
bool[] settled               # true when pressure_pa is within tolerance of setpoint_pa
float64[] settle_time_s      # time the last setpoint change took to settle [s]; NaN while not settled
float64 supply_pressure_pa   # pump line pressure [Pa] (pump limit 0.8 MPa)
