//! One master cycle and one drive cycle as the I/O process and the virtual drive run them
//! (sequencer, state machine, process data, scaling) allocate nothing, over many cycles with a
//! fault and its reset in between.

use flexaxis_cia402::{
    AnalogScaling, DriveEvent, DriveScaling, DriveStateMachine, Goal, PositionUnwrapper,
    QuickStopOption, RxPdo, Sequencer, SequencerLimits, TxPdo, MODE_CYCLIC_SYNC_TORQUE,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc` above with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn master_and_drive_cycles_do_not_allocate() {
    let scaling = DriveScaling::new(250.0, 1e6, 40.0).unwrap();
    let accel = AnalogScaling::new(1e-3, 0.0).unwrap();
    let mut drive = DriveStateMachine::new(QuickStopOption::DEFAULT);
    drive.on_event(DriveEvent::InitDone);
    let mut seq = Sequencer::new(Goal::OperationEnabled, SequencerLimits::default());
    let mut unwrap = PositionUnwrapper::new();
    let mut rx = [0u8; RxPdo::SIZE];
    let mut tx = [0u8; TxPdo::SIZE];
    let mut x = i32::MAX as f64 / 1e6 - 0.5;
    let mut sum = 0.0;

    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for n in 0..20_000u32 {
        // Drive side: answer with the inputs.
        TxPdo {
            statusword: drive.statusword(),
            modes_of_operation_display: drive.mode_display(),
            position_actual: scaling.metres_to_position_actual(x),
            velocity_actual: scaling.metres_per_second_to_velocity_actual(1.0),
            torque_actual: 100,
            error_code: drive.error_code(),
        }
        .encode(&mut tx)
        .unwrap();
        // Master side: read the inputs, decide, write the outputs.
        let inputs = TxPdo::decode(&tx).unwrap();
        let x1 = scaling.counts_to_metres(unwrap.update(inputs.position_actual));
        let controlword = match seq.step(inputs.statusword) {
            Ok(out) => out.controlword,
            Err(_) => {
                seq.set_goal(Goal::OperationEnabled);
                seq.safe_controlword()
            }
        };
        let torque = scaling.force_to_target_torque(1234.0 + x1);
        RxPdo {
            controlword,
            modes_of_operation: MODE_CYCLIC_SYNC_TORQUE,
            target_torque: torque.per_mille,
        }
        .encode(&mut rx)
        .unwrap();
        sum += accel.value(n as i16) + scaling.per_mille_to_force(inputs.torque_actual);
        // Drive side: take the outputs.
        let outputs = RxPdo::decode(&rx).unwrap();
        drive
            .set_mode_of_operation(outputs.modes_of_operation)
            .unwrap();
        drive.on_controlword(outputs.controlword);
        match n {
            5_000 => {
                drive.on_event(DriveEvent::FaultRaised { error_code: 0x7300 });
            }
            5_010 => {
                drive.on_event(DriveEvent::FaultReactionDone);
                drive.on_event(DriveEvent::FaultCauseGone);
            }
            _ => {}
        }
        x += 1e-4;
    }
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert_eq!(allocations, 0, "{allocations} allocations in 20000 cycles");
    assert!(sum.is_finite());
    assert_eq!(drive.power_stage(), flexaxis_cia402::PowerStage::Torque);
    assert!(
        unwrap.counts().unwrap() > i64::from(i32::MAX),
        "the counter wrapped"
    );
}
