//! Argument parsers shared by `rpin` and `train`: every number is checked where it is parsed
//! (range, finiteness), so bad input is one line and exit 2 before any work or write. The upper
//! bounds keep a typo from asking for more memory or time than any machine here has.

use clap::ValueEnum;

use crate::model::RpinConfig;

/// Model configurations ([`RpinConfig::preset`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Config {
    Simb,
    SimbSmall,
    Phyre,
    PhyrePlan,
    PhyreSmall,
}

impl Config {
    pub fn preset(self) -> RpinConfig {
        match self {
            Config::Simb => RpinConfig::simb(),
            Config::SimbSmall => RpinConfig::simb_small(),
            Config::Phyre => RpinConfig::phyre(),
            Config::PhyrePlan => RpinConfig::phyre_plan(),
            Config::PhyreSmall => RpinConfig::phyre_small(),
        }
    }
}

/// PHYRE evaluation setups of fold 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Setup {
    #[value(name = "ball_within_template")]
    Within,
    #[value(name = "ball_cross_template")]
    Cross,
}

impl Setup {
    /// PHYRE's name of the setup.
    pub fn name(self) -> &'static str {
        match self {
            Setup::Within => "ball_within_template",
            Setup::Cross => "ball_cross_template",
        }
    }
}

/// Templates whose number is even or odd (held-out checks).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Parity {
    Even,
    Odd,
}

/// A PHYRE action `"X,Y,R"` with finite numbers.
pub fn action(s: &str) -> Result<crate::sim::phyre::Action, String> {
    let bad = || format!("action {s:?} must be X,Y,R with finite numbers");
    let v: Vec<f32> = s
        .split(',')
        .map(|p| float(p).map(|v| v as f32))
        .collect::<Result<_, _>>()
        .map_err(|_| bad())?;
    match v[..] {
        [x, y, r] => Ok(crate::sim::phyre::Action::new(x, y, r)),
        _ => Err(bad()),
    }
}

/// One sandbox setting `NAME=VALUE` (a field of [`crate::sim::phyre::SimParams`]), checked by
/// setting it on the defaults.
pub fn sim_setting(s: &str) -> Result<(String, String), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("sim setting {s:?} must be NAME=VALUE"))?;
    crate::sim::phyre::SimParams::default()
        .set(name, value)
        .map_err(|e| e.to_string())?;
    Ok((name.to_string(), value.to_string()))
}

/// The sandbox's default settings with `settings` applied in order.
pub fn sim_params(settings: &[(String, String)]) -> Result<crate::sim::phyre::SimParams, String> {
    let mut p = crate::sim::phyre::SimParams::default();
    for (name, value) in settings {
        p.set(name, value).map_err(|e| e.to_string())?;
    }
    Ok(p)
}

fn int(s: &str) -> Result<u64, String> {
    s.trim()
        .parse::<u64>()
        .map_err(|_| format!("'{s}' is not a whole number"))
}

/// An integer in `LO..=HI`.
pub fn u64_in<const LO: u64, const HI: u64>(s: &str) -> Result<u64, String> {
    let v = int(s)?;
    if (LO..=HI).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is outside {LO}..={HI}"))
    }
}

/// [`u64_in`] as a `usize`.
pub fn usize_in<const LO: u64, const HI: u64>(s: &str) -> Result<usize, String> {
    u64_in::<LO, HI>(s).and_then(|v| usize::try_from(v).map_err(|e| e.to_string()))
}

fn float(s: &str) -> Result<f64, String> {
    let v = s
        .trim()
        .parse::<f64>()
        .map_err(|_| format!("'{s}' is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{s} is not a finite number"))
    }
}

/// A finite number in `(0, MAX]`.
pub fn positive<const MAX: u64>(s: &str) -> Result<f64, String> {
    let v = float(s)?;
    if v > 0.0 && v <= MAX as f64 {
        Ok(v)
    } else {
        Err(format!("{v} is outside (0, {MAX}]"))
    }
}

/// A finite number in `[0, MAX]`.
pub fn non_negative<const MAX: u64>(s: &str) -> Result<f64, String> {
    let v = float(s)?;
    if (0.0..=MAX as f64).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is outside [0, {MAX}]"))
    }
}

/// [`non_negative`] as an `f32`.
pub fn non_negative_f32<const MAX: u64>(s: &str) -> Result<f32, String> {
    non_negative::<MAX>(s).map(|v| v as f32)
}

/// [`positive`] as an `f32`.
pub fn positive_f32<const MAX: u64>(s: &str) -> Result<f32, String> {
    positive::<MAX>(s).map(|v| v as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_checked_where_parsed() {
        assert_eq!(u64_in::<1, 10>("10"), Ok(10));
        assert!(u64_in::<1, 10>("0").is_err());
        assert!(u64_in::<1, 10>("11").is_err());
        assert!(u64_in::<1, 10>("18446744073709551616").is_err());
        assert!(u64_in::<1, 10>("-1").is_err());
        assert_eq!(positive::<1>("1e-3"), Ok(1e-3));
        for bad in ["NaN", "inf", "-inf", "0", "-1", "1.5", "x"] {
            assert!(positive::<1>(bad).is_err(), "{bad}");
        }
        assert_eq!(non_negative::<1>("0"), Ok(0.0));
        assert!(non_negative::<1>("NaN").is_err());
        assert!(non_negative::<1>("-0.1").is_err());
    }
}
