//! `iarctl console` under tmux (helper h22-tui).
