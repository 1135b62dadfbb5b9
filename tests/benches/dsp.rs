//! `cargo bench --bench dsp`: the signal-core kernels under divan. The same kernels
//! print their figures, beside a scipy/numpy baseline, through `iarctl bench dsp`.

use divan::{Bencher, black_box};
use iar::dsp::{
    AveragingDecimator, DigitalButterworth4, DoubleIntegrator, Method, Quantiser, Rounding,
};
use iar::study::das::{self, DasPoint, Sweep};

const N: usize = 1 << 20;

fn main() {
    divan::main();
}

#[divan::bench]
fn butterworth4_biquad(b: Bencher) {
    let x = iar::bench::test_signal(N);
    let mut y = vec![0.0; N];
    let mut f = DigitalButterworth4::new(40.0, 1000.0).unwrap();
    b.counter(divan::counter::ItemsCount::new(N))
        .bench_local(|| {
            f.process(black_box(&x), &mut y);
            black_box(&y);
        });
}

#[divan::bench(args = ["trapezoidal", "adams-moulton-3", "simpson-1-3", "adams-bashforth-listing"])]
fn double_integration(b: Bencher, method: &str) {
    let x = iar::bench::test_signal(N);
    let mut y = vec![0.0; N];
    let mut d = DoubleIntegrator::new(Method::from_name(method).unwrap(), 1e-3);
    b.counter(divan::counter::ItemsCount::new(N))
        .bench_local(|| {
            for (xi, yi) in x.iter().zip(y.iter_mut()) {
                *yi = d.step(*xi).position;
            }
            black_box(&y);
        });
}

#[divan::bench]
fn quantiser_16bit(b: Bencher) {
    let x = iar::bench::test_signal(N);
    let mut y = vec![0.0; N];
    let q = Quantiser::new(16, 4.0, Rounding::TowardZero).unwrap();
    b.counter(divan::counter::ItemsCount::new(N))
        .bench_local(|| {
            for (xi, yi) in x.iter().zip(y.iter_mut()) {
                *yi = q.step(*xi).value;
            }
            black_box(&y);
        });
}

#[divan::bench]
fn decimator_4to1(b: Bencher) {
    let x = iar::bench::test_signal(N);
    let mut y = vec![0.0; N / 4 + 1];
    let mut d = AveragingDecimator::new(4).unwrap();
    b.counter(divan::counter::ItemsCount::new(N))
        .bench_local(|| black_box(d.process(black_box(&x), &mut y)));
}

#[divan::bench(sample_count = 5)]
fn das_sweeps_all_three() {
    for kind in [Sweep::Bandwidth, Sweep::Rate, Sweep::Bits] {
        black_box(das::sweep(kind, &DasPoint::default()).unwrap());
    }
}
