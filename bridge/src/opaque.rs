//! Byte-for-byte stand-ins for the fleet's wire types.
//!
//! The bridge never interprets a sample: it moves its bytes. iceoryx2 checks a port's payload
//! by type name, size and alignment, so each type of `formation::msg` gets a twin here with the
//! same `#[type_name]`, size and alignment whose only field is its bytes. A port typed with a
//! twin opens the very service the real type opened, and what it reads is the sample exactly
//! as its publisher wrote it, padding-free `#[repr(C)]` and all (see `formation::msg`).
//! No `unsafe` and no field-by-field re-encoding: the bytes cross the network unchanged.

use formation::msg::{
    CommandMsg, PerturbMsg, PoseStateEntry, PosesHeader, StepRecordHeader, StepRobotEntry,
};
use iceoryx2::prelude::ZeroCopySend;

macro_rules! twin {
    ($(#[$doc:meta])* $name:ident, $real:ty, $type_name:tt) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
        #[type_name($type_name)]
        #[repr(C)]
        #[repr(align(8))]
        pub struct $name {
            /// The sample's bytes, as the publisher laid them out.
            pub bytes: [u8; core::mem::size_of::<$real>()],
        }

        const _: () = assert!(
            core::mem::size_of::<$name>() == core::mem::size_of::<$real>()
                && core::mem::align_of::<$name>() == core::mem::align_of::<$real>()
        );

        impl Default for $name {
            fn default() -> Self {
                Self {
                    bytes: [0; core::mem::size_of::<$real>()],
                }
            }
        }

        impl $name {
            /// Size of the wire type in bytes.
            pub const SIZE: usize = core::mem::size_of::<$real>();

            /// The twin holding `bytes`, or `None` if there are not exactly [`Self::SIZE`].
            pub fn from_bytes(bytes: &[u8]) -> Option<Self> {
                Some(Self {
                    bytes: bytes.try_into().ok()?,
                })
            }
        }

        impl Twin for $name {
            const SIZE: usize = <$name>::SIZE;

            fn from_bytes(bytes: &[u8]) -> Option<Self> {
                <$name>::from_bytes(bytes)
            }

            fn bytes(&self) -> &[u8] {
                &self.bytes
            }
        }
    };
}

/// What the bridge needs of any twin: its size and its bytes, both ways.
pub trait Twin: Copy + Default + core::fmt::Debug + ZeroCopySend + 'static {
    /// Size of the wire type in bytes.
    const SIZE: usize;
    /// The twin holding `bytes`, or `None` if there are not exactly [`Self::SIZE`].
    fn from_bytes(bytes: &[u8]) -> Option<Self>;
    /// The sample's bytes.
    fn bytes(&self) -> &[u8];
}

twin!(
    /// Twin of [`PoseStateEntry`] (`formation::PoseEntryV2`), the poses service's payload.
    PoseBytes,
    PoseStateEntry,
    "formation::PoseEntryV2"
);
twin!(
    /// Twin of [`PosesHeader`] (`formation::PosesHeaderV2`).
    PosesHeaderBytes,
    PosesHeader,
    "formation::PosesHeaderV2"
);
twin!(
    /// Twin of [`CommandMsg`] (`formation::CommandMsgV1`).
    CommandBytes,
    CommandMsg,
    "formation::CommandMsgV1"
);
twin!(
    /// Twin of [`PerturbMsg`] (`formation::PerturbMsgV2`).
    PerturbBytes,
    PerturbMsg,
    "formation::PerturbMsgV2"
);
twin!(
    /// Twin of [`StepRecordHeader`] (`formation::StepRecordHeaderV1`).
    StepHeaderBytes,
    StepRecordHeader,
    "formation::StepRecordHeaderV1"
);
twin!(
    /// Twin of [`StepRobotEntry`] (`formation::StepRobotEntryV1`).
    StepRobotBytes,
    StepRobotEntry,
    "formation::StepRobotEntryV1"
);

/// Reads the native-endian `u64` at `offset` of `bytes` (a timestamp of a wire type).
pub fn u64_at(bytes: &[u8], offset: usize) -> Option<u64> {
    let b = bytes.get(offset..offset + 8)?;
    Some(u64::from_ne_bytes(b.try_into().ok()?))
}

/// Reads the native-endian `u32` at `offset` of `bytes` (an agent id of a wire type).
pub fn u32_at(bytes: &[u8], offset: usize) -> Option<u32> {
    let b = bytes.get(offset..offset + 4)?;
    Some(u32::from_ne_bytes(b.try_into().ok()?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::offset_of;

    #[test]
    #[allow(unsafe_code)] // `type_name` is an unsafe trait fn; it only returns a &'static str.
    fn twins_carry_the_real_types_names() {
        // SAFETY: `type_name` has no preconditions; it is unsafe only because implementing it is.
        unsafe {
            assert_eq!(
                <PoseBytes as ZeroCopySend>::type_name(),
                <PoseStateEntry as ZeroCopySend>::type_name()
            );
            assert_eq!(
                <PosesHeaderBytes as ZeroCopySend>::type_name(),
                <PosesHeader as ZeroCopySend>::type_name()
            );
            assert_eq!(
                <CommandBytes as ZeroCopySend>::type_name(),
                <CommandMsg as ZeroCopySend>::type_name()
            );
            assert_eq!(
                <PerturbBytes as ZeroCopySend>::type_name(),
                <PerturbMsg as ZeroCopySend>::type_name()
            );
            assert_eq!(
                <StepHeaderBytes as ZeroCopySend>::type_name(),
                <StepRecordHeader as ZeroCopySend>::type_name()
            );
            assert_eq!(
                <StepRobotBytes as ZeroCopySend>::type_name(),
                <StepRobotEntry as ZeroCopySend>::type_name()
            );
        }
    }

    #[test]
    fn fields_are_read_back_from_the_bytes_at_their_offsets() {
        let cmd = CommandMsg {
            k: 7,
            t_publish_ns: 123_456_789,
            agent_id: 3,
            ..Default::default()
        };
        let mut bytes = Vec::new();
        bytes.extend_from_slice(&cmd.k.to_ne_bytes());
        bytes.extend_from_slice(&cmd.scenario_hash.to_ne_bytes());
        bytes.extend_from_slice(&cmd.v.to_ne_bytes());
        bytes.extend_from_slice(&cmd.w.to_ne_bytes());
        bytes.extend_from_slice(&cmd.t_wake_ns.to_ne_bytes());
        bytes.extend_from_slice(&cmd.t_publish_ns.to_ne_bytes());
        bytes.extend_from_slice(&cmd.agent_id.to_ne_bytes());
        bytes.extend_from_slice(&cmd._reserved.to_ne_bytes());
        assert_eq!(bytes.len(), CommandBytes::SIZE);
        assert_eq!(
            u64_at(&bytes, offset_of!(CommandMsg, t_publish_ns)),
            Some(123_456_789)
        );
        assert_eq!(u32_at(&bytes, offset_of!(CommandMsg, agent_id)), Some(3));
        assert_eq!(u64_at(&bytes, CommandBytes::SIZE - 4), None);
        assert!(CommandBytes::from_bytes(&bytes).is_some());
        assert!(CommandBytes::from_bytes(&bytes[1..]).is_none());
    }
}
