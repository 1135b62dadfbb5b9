/* placeholder: replaced by the page (h22-web) */
