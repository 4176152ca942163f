//! Every figure the command line draws, as SVG, one file per command: [`beta`] (`shaker front
//! --plot`: β against Γ), [`front_run`] (`shaker sim front --plot`: A(t) and dA/dt against P),
//! [`growth`] (`shaker growth`: Figs. 5 and 6 and β(Γ) with its fit), [`energy`] (`shaker sim
//! energy-curve --plot`: Fig. 7). Each takes the command's results and knows nothing of how they
//! were measured. The scan's phase diagram (Fig. 4) is the scan report's
//! (`shaker_protocols::scan::report`), since the daemon's runs write it too.

pub mod beta;
pub mod energy;
pub mod front_run;
pub mod growth;
