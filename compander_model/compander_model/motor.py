"""Motor speed controller: PI on the motor speed error, limited to the motor's maximum torque (paper Sec. 5.1).

T_m = Kp (omega_set - omega_M) + Ki z, dz/dt = omega_set - omega_M while unsaturated. When |T_m| would exceed
T_max the torque is held at +-T_max and the integral is frozen (conditional-integration anti-windup); the switch back
is bumpless because z is unchanged.
"""

from dataclasses import dataclass


@dataclass(frozen=True)
class SpeedController:
    kp_N_m_s_rad: float
    ki_N_m_rad: float
    max_torque_N_m: float

    @classmethod
    def from_params(cls, params):
        return cls(params["motor.kp_N_m_s_rad"], params["motor.ki_N_m_rad"], params["motor.max_torque_N_m"])

    def command(self, setpoint_rad_s: float, speed_rad_s: float, integral: float) -> float:
        """Unlimited PI torque command (N m)."""
        return self.kp_N_m_s_rad * (setpoint_rad_s - speed_rad_s) + self.ki_N_m_rad * integral

    def mode(self, setpoint_rad_s: float, speed_rad_s: float, integral: float) -> int:
        """0 when the PI output is within the torque limit, else the sign of the saturated torque."""
        t = self.command(setpoint_rad_s, speed_rad_s, integral)
        if abs(t) <= self.max_torque_N_m:
            return 0
        return 1 if t > 0 else -1

    def torque(self, setpoint_rad_s: float, speed_rad_s: float, integral: float) -> float:
        """Limited torque (N m)."""
        t = self.command(setpoint_rad_s, speed_rad_s, integral)
        return max(-self.max_torque_N_m, min(self.max_torque_N_m, t))
