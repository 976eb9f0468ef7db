//! The official one-stack hourglass of pre-activation bottlenecks (`hg_bn.py`, `hg_bn_small.py`).

use burn::tensor::activation::relu;
use burn::tensor::module::{interpolate, max_pool2d};
use burn::tensor::ops::{InterpolateMode, InterpolateOptions, MaxPoolOptions};
use burn::tensor::{Device, Tensor};

use super::config::BackboneConfig;
use super::layers::{join, Bn, Conv, Init, Visitor};

/// Pre-activation bottleneck, expansion 2.
pub struct Bottleneck {
    bn1: Bn,
    conv1: Conv,
    bn2: Bn,
    conv2: Conv,
    bn3: Bn,
    conv3: Conv,
    downsample: Option<Conv>,
}

impl Bottleneck {
    fn new(inplanes: usize, planes: usize, init: &mut Init, device: &Device) -> Self {
        let downsample = (inplanes != planes * 2)
            .then(|| Conv::new(inplanes, planes * 2, 1, 1, 0, init, device));
        Bottleneck {
            bn1: Bn::new(inplanes, device),
            conv1: Conv::new(inplanes, planes, 1, 1, 0, init, device),
            bn2: Bn::new(planes, device),
            conv2: Conv::new(planes, planes, 3, 1, 1, init, device),
            bn3: Bn::new(planes, device),
            conv3: Conv::new(planes, planes * 2, 1, 1, 0, init, device),
            downsample,
        }
    }

    fn forward(&self, x: Tensor<4>, train: bool) -> Tensor<4> {
        let out = self.conv1.forward(relu(self.bn1.forward(x.clone(), train)));
        let out = self.conv2.forward(relu(self.bn2.forward(out, train)));
        let out = self.conv3.forward(relu(self.bn3.forward(out, train)));
        let residual = match &self.downsample {
            Some(d) => d.forward(x),
            None => x,
        };
        out + residual
    }

    fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        self.bn1.visit(&join(prefix, "bn1"), v);
        self.conv1.visit(&join(prefix, "conv1"), v);
        self.bn2.visit(&join(prefix, "bn2"), v);
        self.conv2.visit(&join(prefix, "conv2"), v);
        self.bn3.visit(&join(prefix, "bn3"), v);
        self.conv3.visit(&join(prefix, "conv3"), v);
        if let Some(d) = &mut self.downsample {
            d.visit(&join(prefix, "downsample.0"), v);
        }
    }
}

/// `nn.Sequential` of bottlenecks.
struct Residual {
    blocks: Vec<Bottleneck>,
}

impl Residual {
    fn new(inplanes: usize, planes: usize, n: usize, init: &mut Init, device: &Device) -> Self {
        let mut blocks = vec![Bottleneck::new(inplanes, planes, init, device)];
        for _ in 1..n {
            blocks.push(Bottleneck::new(planes * 2, planes, init, device));
        }
        Residual { blocks }
    }

    fn forward(&self, mut x: Tensor<4>, train: bool) -> Tensor<4> {
        for b in &self.blocks {
            x = b.forward(x, train);
        }
        x
    }

    fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        for (i, b) in self.blocks.iter_mut().enumerate() {
            b.visit(&join(prefix, &i.to_string()), v);
        }
    }
}

fn pool2(x: Tensor<4>) -> Tensor<4> {
    let [n, c, h, w] = x.dims();
    if x.device().is_autodiff() || h % 2 == 1 || w % 2 == 1 {
        return max_pool2d(x, MaxPoolOptions::new([2, 2]).with_stride([2, 2]));
    }
    // At inference, the max of row pairs and then of neighbours: the CPU backend's pool also
    // finds every maximum's index, which took 7 % of the backbone in the browser. Training
    // keeps the pool, whose gradient goes to the first maximum as PyTorch's does.
    let rows = x.reshape([n * c * h / 2, 2, w]);
    rows.clone()
        .narrow(1, 0, 1)
        .max_pair(rows.narrow(1, 1, 1))
        .reshape([n * c * h / 2, w / 2, 2])
        .max_dim(2)
        .reshape([n, c, h / 2, w / 2])
}

/// PyTorch's default `F.interpolate(x, size)` (nearest, floor). An exact 2x upsample is a
/// broadcast, which is cheaper and exact; other sizes use burn's nearest mode.
fn upsample_to(x: Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    let [n, c, lh, lw] = x.dims();
    if lh * 2 == h && lw * 2 == w {
        x.reshape([n * c * lh, 1, lw, 1])
            .expand([n * c * lh, 2, lw, 2])
            .reshape([n, c, h, w])
    } else {
        interpolate(
            x,
            InterpolateOptions::new(InterpolateMode::Nearest).with_output_size([h, w]),
        )
    }
}

pub struct Hourglass {
    conv1: Conv,
    bn1: Bn,
    layer1: Residual,
    layer2: Residual,
    layer3: Residual,
    /// `hg[i]` holds the residuals of level i+1 (3 each, 4 at the innermost level).
    hg: Vec<Vec<Residual>>,
    res: Residual,
    fc_conv: Conv,
    fc_bn: Bn,
    score: Conv,
}

impl Hourglass {
    pub fn new(
        cfg: &BackboneConfig,
        in_channels: usize,
        out_channels: usize,
        init: &mut Init,
        device: &Device,
    ) -> Self {
        let mut inplanes = cfg.inplanes;
        let conv1 = Conv::new(in_channels, inplanes, 7, 2, 3, init, device);
        let bn1 = Bn::new(inplanes, device);
        let make = |planes: usize, n: usize, inplanes: &mut usize, init: &mut Init| {
            let r = Residual::new(*inplanes, planes, n, init, device);
            *inplanes = planes * 2;
            r
        };
        let layer1 = make(cfg.inplanes, 1, &mut inplanes, init);
        let layer2 = make(inplanes, 1, &mut inplanes, init);
        let layer3 = make(cfg.num_feats, 1, &mut inplanes, init);
        let f = cfg.num_feats;
        let ch = f * 2;
        let hg = (0..cfg.depth)
            .map(|i| {
                let n = if i == 0 { 4 } else { 3 };
                (0..n)
                    .map(|_| Residual::new(ch, f, cfg.num_blocks, init, device))
                    .collect()
            })
            .collect();
        let res = Residual::new(ch, f, cfg.num_blocks, init, device);
        Hourglass {
            conv1,
            bn1,
            layer1,
            layer2,
            layer3,
            hg,
            res,
            fc_conv: Conv::new(ch, ch, 1, 1, 0, init, device),
            fc_bn: Bn::new(ch, device),
            score: Conv::new(ch, out_channels, 1, 1, 0, init, device),
        }
    }

    fn level(&self, n: usize, x: Tensor<4>, train: bool) -> Tensor<4> {
        let blocks = &self.hg[n - 1];
        let up1 = blocks[0].forward(x.clone(), train);
        let low1 = blocks[1].forward(pool2(x), train);
        let low2 = if n > 1 {
            self.level(n - 1, low1, train)
        } else {
            blocks[3].forward(low1, train)
        };
        let low3 = blocks[2].forward(low2, train);
        let [_, _, h, w] = up1.dims();
        up1 + upsample_to(low3, h, w)
    }

    pub fn forward(&self, x: Tensor<4>, train: bool) -> Tensor<4> {
        let x = relu(self.bn1.forward(self.conv1.forward(x), train));
        let x = self.layer1.forward(x, train);
        let x = pool2(x);
        let x = self.layer2.forward(x, train);
        let x = self.layer3.forward(x, train);
        let y = self.level(self.hg.len(), x, train);
        let y = self.res.forward(y, train);
        let y = relu(self.fc_bn.forward(self.fc_conv.forward(y), train));
        self.score.forward(y)
    }

    pub fn visit(&mut self, prefix: &str, v: &mut dyn Visitor) {
        self.conv1.visit(&join(prefix, "conv1"), v);
        self.bn1.visit(&join(prefix, "bn1"), v);
        self.layer1.visit(&join(prefix, "layer1"), v);
        self.layer2.visit(&join(prefix, "layer2"), v);
        self.layer3.visit(&join(prefix, "layer3"), v);
        for (i, level) in self.hg.iter_mut().enumerate() {
            for (k, r) in level.iter_mut().enumerate() {
                r.visit(&join(prefix, &format!("hg.0.hg.{i}.{k}")), v);
            }
        }
        self.res.visit(&join(prefix, "res.0"), v);
        self.fc_conv.visit(&join(prefix, "fc.0.0"), v);
        self.fc_bn.visit(&join(prefix, "fc.0.1"), v);
        self.score.visit(&join(prefix, "score.0"), v);
    }
}
