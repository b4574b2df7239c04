//! The RTDE field table: every name a controller (5.x) knows, with its value type and whether
//! a client reads it (output), writes it (input) or both.
//!
//! The facts are UR's own type table (the Universal Robots client library's list, 419 names).
//! The numbered registers are recognised by pattern; every other name is listed.

use super::codec::ValueType;

/// Which way a field flows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldDirection {
    /// Controller to client only.
    Output,
    /// Client to controller only.
    Input,
    /// An input that output recipes may also read (the input registers).
    InputReadable,
}

impl FieldDirection {
    /// Whether an output recipe may name it.
    pub fn readable(self) -> bool {
        matches!(self, Self::Output | Self::InputReadable)
    }

    /// Whether an input recipe may name it.
    pub fn writable(self) -> bool {
        matches!(self, Self::Input | Self::InputReadable)
    }
}

/// A field's type and direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldInfo {
    /// Its value type.
    pub value_type: ValueType,
    /// Its direction.
    pub direction: FieldDirection,
}

const NAMED: &[(&str, ValueType, FieldDirection)] = &[
    ("speed_slider_mask", ValueType::Uint32, FieldDirection::Input),
    ("speed_slider_fraction", ValueType::Double, FieldDirection::Input),
    (
        "standard_digital_output_mask",
        ValueType::Uint8,
        FieldDirection::Input,
    ),
    ("standard_digital_output", ValueType::Uint8, FieldDirection::Input),
    (
        "configurable_digital_output_mask",
        ValueType::Uint8,
        FieldDirection::Input,
    ),
    (
        "configurable_digital_output",
        ValueType::Uint8,
        FieldDirection::Input,
    ),
    (
        "standard_analog_output_mask",
        ValueType::Uint8,
        FieldDirection::Input,
    ),
    (
        "standard_analog_output_type",
        ValueType::Uint8,
        FieldDirection::Input,
    ),
    (
        "standard_analog_output_0",
        ValueType::Double,
        FieldDirection::Input,
    ),
    (
        "standard_analog_output_1",
        ValueType::Double,
        FieldDirection::Input,
    ),
    (
        "external_force_torque",
        ValueType::Vector6d,
        FieldDirection::Input,
    ),
    (
        "input_bit_registers0_to_31",
        ValueType::Uint32,
        FieldDirection::InputReadable,
    ),
    (
        "input_bit_registers32_to_63",
        ValueType::Uint32,
        FieldDirection::InputReadable,
    ),
    ("timestamp", ValueType::Double, FieldDirection::Output),
    ("target_q", ValueType::Vector6d, FieldDirection::Output),
    ("target_qd", ValueType::Vector6d, FieldDirection::Output),
    ("target_qdd", ValueType::Vector6d, FieldDirection::Output),
    ("target_current", ValueType::Vector6d, FieldDirection::Output),
    ("target_moment", ValueType::Vector6d, FieldDirection::Output),
    ("actual_q", ValueType::Vector6d, FieldDirection::Output),
    ("actual_qd", ValueType::Vector6d, FieldDirection::Output),
    ("actual_current", ValueType::Vector6d, FieldDirection::Output),
    (
        "actual_current_window",
        ValueType::Vector6d,
        FieldDirection::Output,
    ),
    (
        "actual_current_as_torque",
        ValueType::Vector6d,
        FieldDirection::Output,
    ),
    (
        "joint_control_output",
        ValueType::Vector6d,
        FieldDirection::Output,
    ),
    ("actual_TCP_pose", ValueType::Vector6d, FieldDirection::Output),
    ("actual_TCP_speed", ValueType::Vector6d, FieldDirection::Output),
    ("actual_TCP_force", ValueType::Vector6d, FieldDirection::Output),
    ("target_TCP_pose", ValueType::Vector6d, FieldDirection::Output),
    ("target_TCP_speed", ValueType::Vector6d, FieldDirection::Output),
    ("tcp_offset", ValueType::Vector6d, FieldDirection::Output),
    (
        "actual_TCP_acceleration",
        ValueType::Vector6d,
        FieldDirection::Output,
    ),
    (
        "target_TCP_acceleration",
        ValueType::Vector6d,
        FieldDirection::Output,
    ),
    (
        "actual_digital_input_bits",
        ValueType::Uint64,
        FieldDirection::Output,
    ),
    (
        "actual_configurable_digital_input_bits",
        ValueType::Uint64,
        FieldDirection::Output,
    ),
    ("joint_temperatures", ValueType::Vector6d, FieldDirection::Output),
    ("actual_execution_time", ValueType::Double, FieldDirection::Output),
    ("target_execution_time", ValueType::Double, FieldDirection::Output),
    ("robot_mode", ValueType::Int32, FieldDirection::Output),
    ("joint_mode", ValueType::Vector6Int32, FieldDirection::Output),
    ("safety_mode", ValueType::Int32, FieldDirection::Output),
    ("safety_status", ValueType::Int32, FieldDirection::Output),
    (
        "actual_tool_accelerometer",
        ValueType::Vector3d,
        FieldDirection::Output,
    ),
    ("speed_scaling", ValueType::Double, FieldDirection::Output),
    ("target_speed_fraction", ValueType::Double, FieldDirection::Output),
    ("actual_momentum", ValueType::Double, FieldDirection::Output),
    ("actual_main_voltage", ValueType::Double, FieldDirection::Output),
    ("actual_robot_voltage", ValueType::Double, FieldDirection::Output),
    ("actual_robot_current", ValueType::Double, FieldDirection::Output),
    (
        "actual_joint_voltage",
        ValueType::Vector6d,
        FieldDirection::Output,
    ),
    (
        "actual_digital_output_bits",
        ValueType::Uint64,
        FieldDirection::Output,
    ),
    (
        "actual_configurable_digital_output_bits",
        ValueType::Uint64,
        FieldDirection::Output,
    ),
    ("runtime_state", ValueType::Uint32, FieldDirection::Output),
    ("elbow_position", ValueType::Vector3d, FieldDirection::Output),
    ("elbow_velocity", ValueType::Vector3d, FieldDirection::Output),
    ("robot_status_bits", ValueType::Uint32, FieldDirection::Output),
    ("safety_status_bits", ValueType::Uint32, FieldDirection::Output),
    ("analog_io_types", ValueType::Uint32, FieldDirection::Output),
    (
        "standard_analog_input0",
        ValueType::Double,
        FieldDirection::Output,
    ),
    (
        "standard_analog_input1",
        ValueType::Double,
        FieldDirection::Output,
    ),
    (
        "standard_analog_output0",
        ValueType::Double,
        FieldDirection::Output,
    ),
    (
        "standard_analog_output1",
        ValueType::Double,
        FieldDirection::Output,
    ),
    ("io_current", ValueType::Double, FieldDirection::Output),
    (
        "output_bit_registers0_to_31",
        ValueType::Uint32,
        FieldDirection::Output,
    ),
    (
        "output_bit_registers32_to_63",
        ValueType::Uint32,
        FieldDirection::Output,
    ),
    (
        "actual_robot_energy_consumed",
        ValueType::Double,
        FieldDirection::Output,
    ),
    (
        "actual_robot_braking_energy_dissipated",
        ValueType::Double,
        FieldDirection::Output,
    ),
    ("encoder0_raw", ValueType::Int32, FieldDirection::Output),
    ("encoder1_raw", ValueType::Int32, FieldDirection::Output),
    ("euromap67_input_bits", ValueType::Uint32, FieldDirection::Output),
    ("euromap67_output_bits", ValueType::Uint32, FieldDirection::Output),
    ("euromap67_24V_voltage", ValueType::Double, FieldDirection::Output),
    ("euromap67_24V_current", ValueType::Double, FieldDirection::Output),
    ("tool_mode", ValueType::Uint32, FieldDirection::Output),
    (
        "tool_analog_input_types",
        ValueType::Uint32,
        FieldDirection::Output,
    ),
    ("tool_analog_input0", ValueType::Double, FieldDirection::Output),
    ("tool_analog_input1", ValueType::Double, FieldDirection::Output),
    ("tool_output_voltage", ValueType::Int32, FieldDirection::Output),
    ("tool_output_current", ValueType::Double, FieldDirection::Output),
    ("tool_temperature", ValueType::Double, FieldDirection::Output),
    ("tool_output_mode", ValueType::Uint8, FieldDirection::Output),
    (
        "tool_digital_output0_mode",
        ValueType::Uint8,
        FieldDirection::Output,
    ),
    (
        "tool_digital_output1_mode",
        ValueType::Uint8,
        FieldDirection::Output,
    ),
    ("tcp_force_scalar", ValueType::Double, FieldDirection::Output),
    (
        "joint_position_deviation_ratio",
        ValueType::Double,
        FieldDirection::Output,
    ),
    (
        "collision_detection_ratio",
        ValueType::Double,
        FieldDirection::Output,
    ),
    ("ft_raw_wrench", ValueType::Vector6d, FieldDirection::Output),
    (
        "wrench_calc_from_currents",
        ValueType::Vector6d,
        FieldDirection::Output,
    ),
    ("payload", ValueType::Double, FieldDirection::Output),
    ("payload_cog", ValueType::Vector3d, FieldDirection::Output),
    ("payload_inertia", ValueType::Vector6d, FieldDirection::Output),
    ("script_control_line", ValueType::Uint32, FieldDirection::Output),
    ("time_scale_source", ValueType::Int32, FieldDirection::Output),
    ("target_gravity", ValueType::Vector3d, FieldDirection::Output),
    (
        "target_base_acceleration",
        ValueType::Vector6d,
        FieldDirection::Output,
    ),
    ("control_step", ValueType::Uint64, FieldDirection::Output),
    ("target_base_wrench", ValueType::Vector6d, FieldDirection::Output),
    (
        "tool_digital_output_mask",
        ValueType::Uint8,
        FieldDirection::Input,
    ),
    ("tool_digital_output", ValueType::Uint8, FieldDirection::Input),
];

fn register_index(name: &str, prefix: &str) -> Option<u32> {
    let digits = name.strip_prefix(prefix)?;
    if digits.is_empty() || digits.len() > 3 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    if digits.len() > 1 && digits.starts_with('0') {
        return None;
    }
    digits.parse().ok()
}

/// The type and direction of a field, `None` for a name the controller does not know
/// (it answers `NOT_FOUND`).
pub fn lookup(name: &str) -> Option<FieldInfo> {
    let patterns: [(&str, std::ops::RangeInclusive<u32>, ValueType, FieldDirection); 6] = [
        (
            "input_bit_register_",
            64..=127,
            ValueType::Bool,
            FieldDirection::InputReadable,
        ),
        (
            "input_int_register_",
            0..=47,
            ValueType::Int32,
            FieldDirection::InputReadable,
        ),
        (
            "input_double_register_",
            0..=47,
            ValueType::Double,
            FieldDirection::InputReadable,
        ),
        (
            "output_bit_register_",
            64..=127,
            ValueType::Bool,
            FieldDirection::Output,
        ),
        (
            "output_int_register_",
            0..=47,
            ValueType::Int32,
            FieldDirection::Output,
        ),
        (
            "output_double_register_",
            0..=47,
            ValueType::Double,
            FieldDirection::Output,
        ),
    ];
    for (prefix, range, value_type, direction) in patterns {
        if let Some(i) = register_index(name, prefix) {
            return range.contains(&i).then_some(FieldInfo {
                value_type,
                direction,
            });
        }
    }
    NAMED
        .iter()
        .find(|(n, _, _)| *n == name)
        .map(|&(_, value_type, direction)| FieldInfo {
            value_type,
            direction,
        })
}

/// Every name in the table, registers included (419 names).
pub fn all_names() -> Vec<String> {
    let mut names: Vec<String> = NAMED.iter().map(|(n, _, _)| (*n).to_string()).collect();
    for (prefix, range) in [
        ("input_bit_register_", 64..=127),
        ("input_int_register_", 0..=47),
        ("input_double_register_", 0..=47),
        ("output_bit_register_", 64..=127),
        ("output_int_register_", 0..=47),
        ("output_double_register_", 0..=47),
    ] {
        names.extend(range.map(|i| format!("{prefix}{i}")));
    }
    names
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registers_by_pattern_with_bounds() {
        assert_eq!(
            lookup("input_int_register_47").map(|f| f.value_type),
            Some(ValueType::Int32)
        );
        assert_eq!(lookup("input_int_register_48"), None);
        assert_eq!(lookup("input_int_register_024"), None);
        assert_eq!(lookup("output_bit_register_63"), None);
        assert_eq!(
            lookup("output_bit_register_64").map(|f| f.value_type),
            Some(ValueType::Bool)
        );
        assert_eq!(
            lookup("actual_tool_accelerometer").map(|f| f.value_type),
            Some(ValueType::Vector3d)
        );
        assert_eq!(lookup("bogus_field"), None);
    }

    #[test]
    fn table_has_every_name_once() {
        let names = all_names();
        assert_eq!(names.len(), 419);
        let unique: std::collections::HashSet<_> = names.iter().collect();
        assert_eq!(unique.len(), names.len());
    }
}
