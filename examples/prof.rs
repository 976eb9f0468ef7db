use std::time::Instant;
use burn::tensor::{Device, Tensor, TensorData};
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use rpin::model::{Rpin, RpinConfig};
fn main() {
    let cfg = RpinConfig::simb();
    for dev in [Device::flex(), Device::flex().autodiff()] {
        let model = Rpin::new(&cfg, 0, &dev).unwrap();
        let b = rpin::bench::dummy_batch(&cfg, 32, &dev);
        for _ in 0..2 {
            let t0 = Instant::now();
            let s = model.encode(&b, dev.is_autodiff(), None);
            let _ = s.clone().into_data();
            let t1 = Instant::now();
            let o = model.forward(&b, 20, dev.is_autodiff(), None).unwrap();
            let _ = o.boxes.clone().into_data();
            let t2 = Instant::now();
            println!("autodiff={} encode {:.0} ms, full fwd {:.0} ms", dev.is_autodiff(), (t1-t0).as_secs_f64()*1e3, (t2-t1).as_secs_f64()*1e3);
        }
    }
    let dev = Device::flex();
    // conv micro-benchmarks
    for (n, c, h, k) in [(96usize, 64usize, 3usize, 3usize), (96, 128, 3, 3), (128, 64, 16, 3), (128, 32, 32, 3), (384, 64, 3, 3)] {
        let x: Tensor<4> = Tensor::from_data(TensorData::new(vec![0.5f32; n*c*h*h], [n, c, h, h]), &dev);
        let w: Tensor<4> = Tensor::from_data(TensorData::new(vec![0.01f32; 64*c*k*k], [64, c, k, k]), &dev);
        let _ = conv2d(x.clone(), w.clone(), None, ConvOptions::new([1,1],[1,1],[1,1],1)).into_data();
        let t0 = Instant::now();
        for _ in 0..10 { let _ = conv2d(x.clone(), w.clone(), None, ConvOptions::new([1,1],[1,1],[1,1],1)).into_data(); }
        let ms = t0.elapsed().as_secs_f64()*100.0;
        let flops = 2.0*(n*64*h*h*c*k*k) as f64;
        println!("conv n{n} c{c} {h}x{h} k{k}: {ms:.2} ms, {:.1} GFLOP/s", flops/ms/1e6);
        // as matmul (im2col-free for 1x1 equivalence): [n*h*h, c*k*k] x [c*k*k, 64]
        let a: Tensor<2> = Tensor::from_data(TensorData::new(vec![0.5f32; n*h*h*c*k*k], [n*h*h, c*k*k]), &dev);
        let bm: Tensor<2> = Tensor::from_data(TensorData::new(vec![0.01f32; c*k*k*64], [c*k*k, 64]), &dev);
        let t0 = Instant::now();
        for _ in 0..10 { let _ = a.clone().matmul(bm.clone()).into_data(); }
        let ms2 = t0.elapsed().as_secs_f64()*100.0;
        println!("   matmul equiv: {ms2:.2} ms, {:.1} GFLOP/s", flops/ms2/1e6);
    }
}
