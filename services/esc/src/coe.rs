//! CANopen over EtherCAT: the mailbox SDO server and the object dictionary behind it.
